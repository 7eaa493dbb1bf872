"""The exact McNemar test that `deepgrasp demo` reports between the learned grasps and the control."""
import pytest
from scipy.stats import binomtest

from deepgrasp_ros.evaluation.significance import exact_mcnemar, paired_comparison


@pytest.mark.parametrize('b, c', [(28, 8), (5, 5), (44, 0), (3, 9), (1, 0), (12, 13)])
def test_exact_mcnemar_is_the_two_sided_binomial_test_of_the_discordant_pairs(b, c):
    assert exact_mcnemar(b, c) == pytest.approx(binomtest(b, b + c, 0.5).pvalue, rel=1e-12)


def test_known_values_and_symmetry():
    assert exact_mcnemar(5, 0) == pytest.approx(2 / 32)
    assert exact_mcnemar(0, 0) == 1.0
    assert exact_mcnemar(7, 2) == exact_mcnemar(2, 7)


def test_paired_comparison_counts_only_discordant_scenes_as_evidence():
    outcomes = [(True, True)] * 50 + [(True, False)] * 10 + [(False, False)] * 40
    result = paired_comparison(outcomes)
    assert (result['pairs'], result['only_first'], result['only_second'], result['both'], result['neither']) == \
        (100, 10, 0, 50, 40)
    assert result['p_value'] == pytest.approx(2 / 1024)
    # concordant scenes add no evidence: the same discordant split gives the same p whatever else happened
    assert paired_comparison(outcomes[50:])['p_value'] == result['p_value']


def test_negative_counts_are_refused():
    with pytest.raises(ValueError, match='non-negative'):
        exact_mcnemar(-1, 3)
