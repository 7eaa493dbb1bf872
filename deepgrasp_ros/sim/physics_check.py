"""Labels and the paper's control against physics: which rectangles really hold when the gripper executes them.

For one gripper setting (baxter_wide, baxter_thin, pr2) and a number of scenes of an object split, every oracle
label of the scene (parametrised with that setting's opening and closed width) and the paper's control rectangle
(a fixed-size rectangle at the object's centroid, the plates along its principal axis; here the setting's full
opening wide and 2 cm long at the object's depth) are executed physically: approach from 10 cm along the grasp
frame's approach axis, close with the grip force, lift 30 cm, hold 1 s; a rectangle holds when the object is still
between the fingers and lifted. The world is restored between executions, so every rectangle starts from the same
settled scene. `deepgrasp sim-check` is the command.
"""
from __future__ import annotations

import time
from collections import Counter, defaultdict

import numpy as np

from deepgrasp_ros.sim.gripper import gripper_spec

CONTROL_PLATE_M = 0.02   # the control rectangle's plate length in the grasp plane


def control_rectangle_for(frame, object_label: int, opening_m: float, plate_m: float = CONTROL_PLATE_M):
    """The paper's control rectangle for one object of a rendered frame, sized for a gripper at the object's depth
    (None when the object has no depth in view)."""
    from deepgrasp_ros.core.detection.metrics import control_rectangle

    mask = frame.labels == object_label
    depth = frame.depth_clean[mask]
    depth = depth[np.isfinite(depth)]
    if depth.size == 0:
        return None
    z = float(np.median(depth))
    fx = float(frame.intrinsics.fx)
    return control_rectangle(mask, opening_m * fx / z, plate_m * fx / z)


def _rate(values: list[bool]) -> float | None:
    return float(np.mean(values)) if values else None


def _summary(outcomes: dict) -> dict:
    return {'positives_hold': _rate(outcomes['positive']), 'negatives_hold': _rate(outcomes['negative']),
            'control_hold': _rate(outcomes['control']), 'positives': len(outcomes['positive']),
            'negatives': len(outcomes['negative']), 'controls': len(outcomes['control'])}


def sim_check(setting: str, objects: str = 'test', scenes: int = 50, seed: int = 0, object_set: str | None = None,
              progress: bool = True) -> dict:
    """Execute the labels and the control of `scenes` scenes in physics; hold rates overall and per category."""
    from deepgrasp_ros.sim.world import SimWorld

    spec = gripper_spec(setting)
    world = SimWorld(seed=seed, objects=objects, **({} if object_set is None else {'object_set': object_set}))
    overall = {'positive': [], 'negative': [], 'control': [], 'scenes': 0}
    per_category: dict = defaultdict(lambda: {'positive': [], 'negative': [], 'control': [], 'scenes': 0})
    per_family: dict = defaultdict(lambda: {'positive': [], 'negative': [], 'control': [], 'scenes': 0})
    per_kind: dict = defaultdict(list)
    failures: Counter = Counter()
    control_failures: Counter = Counter()
    graspable_scenes = 0
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=scenes, desc=f'sim-check {setting}', unit='scene', dynamic_ncols=True)
    try:
        for _ in range(scenes):
            world.new_scene()
            frame = world.render(noise=False)
            category = world.objects[0].category
            family = getattr(world.objects[0].spec, 'family', category)
            groups = (overall, per_category[category], per_family[family])
            for group in groups:
                group['scenes'] += 1
            labels = world.labels_for_frame(frame, spec=spec)
            for label in labels:
                outcome = world.execute_rectangle(frame, label.corners, spec)
                kind = 'positive' if label.positive else 'negative'
                for group in groups:
                    group[kind].append(outcome.success)
                per_kind[label.kind].append(outcome.success)
                if label.positive and not outcome.success:
                    failures[outcome.reason.split(':')[0]] += 1
            # the control runs where a viable grasp exists (the paper placed objects so that one did)
            graspable = any(label.positive for label in labels)
            graspable_scenes += graspable
            control = control_rectangle_for(frame, 1, spec.open_width_m) if graspable else None
            if control is not None:
                outcome = world.execute_rectangle(frame, control, spec)
                for group in groups:
                    group['control'].append(outcome.success)
                if not outcome.success:
                    control_failures[outcome.reason.split(':')[0]] += 1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        world.close()
    return {
        'setting': setting, 'open_width_m': spec.open_width_m, 'closed_width_m': spec.closed_width_m,
        'objects': objects, 'object_set': world.object_set, 'seed': seed, 'scenes': scenes,
        'graspable_scenes': graspable_scenes,
        **_summary(overall),
        'per_category': {name: {**_summary(values), 'scenes': values['scenes']}
                         for name, values in sorted(per_category.items())},
        'per_family': {name: {**_summary(values), 'scenes': values['scenes']}
                       for name, values in sorted(per_family.items())},
        'control_hold_all_scenes': (sum(overall['control']) / scenes) if scenes else None,
        'per_kind': {kind: {'n': len(values), 'hold': _rate(values)} for kind, values in sorted(per_kind.items())},
        'positive_failure_reasons': dict(failures), 'control_failure_reasons': dict(control_failures),
        'seconds': float(time.perf_counter() - start),
    }


def format_report(result: dict) -> str:
    """The result as a few lines of text: overall, then per category."""
    def pct(value) -> str:
        return '    -' if value is None else f'{100 * value:5.1f}'

    def row(name: str, values: dict) -> str:
        return (f'  {name:14s} {values["scenes"]:6d}   {pct(values["positives_hold"])} % of {values["positives"]:<4d}'
                f'  {pct(values["negatives_hold"])} % of {values["negatives"]:<4d}'
                f'  {pct(values["control_hold"])} % of {values["controls"]}')

    lines = [f'{result["setting"]}: {result["scenes"]} scenes of {result["object_set"]} {result["objects"]} objects '
             f'({result["seconds"]:.0f} s); the control on the {result["graspable_scenes"]} scenes with a positive',
             f'  {"category":14s} {"scenes":>6s}   {"positives hold":15s}  {"negatives hold":15s}  control holds',
             row('all', result)]
    lines += [row(name, values) for name, values in result['per_category'].items()]
    return '\n'.join(lines)
