"""`deepgrasp demo`: the whole loop on the simulated world, its JSON contract, and its bad-input errors."""
from __future__ import annotations

import json

import pytest

from deepgrasp_ros.cli import main
from deepgrasp_ros.sim.objects import object_split


def test_demo_runs_trials_and_writes_the_contract_json(tmp_path, capsys):
    out = tmp_path / 'demo.json'
    # chance mode needs no trained model, so this runs on a fresh checkout; the loop is the same for the model
    status = main(['demo', '--robot', 'pr2', '--trials', '1', '--objects', 'train', '--mode', 'chance',
                   '--seed', '3', '--json', str(out)])
    assert status == 0
    printed = capsys.readouterr().out
    assert 'trial   1/1' in printed and 'overall' in printed
    result = json.loads(out.read_text())
    assert result['trials'] == 1 and result['robot'] == 'pr2'
    assert 0 <= result['successes'] <= 1 and result['success_rate'] == result['successes']
    baseline = result['baseline']
    assert baseline['trials'] == 1 and baseline['success_rate'] == baseline['successes']
    trial = result['trial_log'][0]
    assert object_split(trial['object_id']) == 'train'   # train objects only
    for method in ('learned', 'control'):
        attempt = trial[method]
        assert isinstance(attempt['lifted'], bool)
        assert attempt['lifted'] or attempt['reason']   # a failure always says why
    assert set(result['per_category']) == {trial['category']}
    # the paired test counts this one scene in exactly one cell, and it is printed
    paired = result['mcnemar']
    learned_won, control_won = trial['learned']['lifted'], trial['control']['lifted']
    assert (paired['learned_only'], paired['control_only']) == (int(learned_won and not control_won),
                                                                int(control_won and not learned_won))
    assert paired['p_value'] == 1.0 and 'exact McNemar p' in printed
    assert result['object_set'] == 'household' and 'others' in result['paper']['per_category']
    # the robot profile runs the depth-only grasp check by default, and each learned attempt says what it did
    assert result['grasp_check'] is True
    check = trial['learned']['grasp_check']
    assert check is None or (check['checked'] >= 1 and isinstance(check['rejected'], dict))


@pytest.mark.parametrize('argv, message', [
    (['--trials', '0'], '--trials must be at least 1'),
    (['--robot', 'ur5'], 'unknown robot profile'),
    (['--model', '/nonexistent/model'], 'no trained model'),
    (['--arm-error', '0.5', '--mode', 'chance'], '--arm-error'),
])
def test_demo_bad_arguments_are_one_line_errors(argv, message, capsys):
    assert main(['demo', '--objects', 'train'] + argv) == 2
    error = capsys.readouterr().err
    assert message in error and 'Traceback' not in error


@pytest.mark.slow
@pytest.mark.ros
def test_demo_through_the_node_graph(tmp_path):
    """The learned grasp through fake camera -> segmentation -> detection -> grasp pose -> executor -> fake robot."""
    out = tmp_path / 'graph.json'
    assert main(['demo', '--robot', 'baxter_thin', '--trials', '1', '--objects', 'train', '--mode', 'chance',
                 '--graph', '--no-baseline', '--seed', '2', '--max-scene-attempts', '20', '--json', str(out)]) == 0
    result = json.loads(out.read_text())
    assert result['pipeline'] == 'graph' and result['trials'] == 1
    attempt = result['trial_log'][0]['learned']
    assert attempt['lifted'] or attempt['reason']
    assert attempt['stage'] != 'detection', attempt['reason']   # the graph delivered a detection to the executor


def test_baxter_chooses_the_gripper_setting_per_object(tmp_path):
    """--robot baxter: wide where the object's graspable parts are 4-8 cm, else thin, as the paper set it per
    object; both methods run with the chosen setting, which each trial records."""
    out = tmp_path / 'baxter.json'
    assert main(['demo', '--robot', 'baxter', '--trials', '2', '--objects', 'train', '--mode', 'chance',
                 '--seed', '1', '--json', str(out)]) == 0
    result = json.loads(out.read_text())
    assert result['robot'] == 'baxter' and set(result['settings']) == {'baxter_wide', 'baxter_thin'}
    assert sum(result['settings'].values()) == result['trials'] == 2
    assert {trial['setting'] for trial in result['trial_log']} <= {'baxter_wide', 'baxter_thin'}


def test_baxter_per_object_settings_are_refused_through_the_node_graph(capsys):
    assert main(['demo', '--robot', 'baxter', '--graph', '--mode', 'chance', '--trials', '1']) == 2
    assert 'one gripper setting' in capsys.readouterr().err
