"""Exact McNemar test for paired trials: learned and control grasps on the same scenes.

Only the discordant scenes (one method lifted, the other did not) carry information; under the null hypothesis
each is equally likely to favour either method, so their split is Binomial(n, 1/2) and the two-sided p-value is
twice the smaller tail (capped at 1). Exact rather than chi-squared because the discordant counts are small.
"""
from math import comb


def exact_mcnemar(only_first: int, only_second: int) -> float:
    """Two-sided exact McNemar p-value from the two discordant counts."""
    if only_first < 0 or only_second < 0:
        raise ValueError(f'discordant counts must be non-negative, got {only_first} and {only_second}')
    n = only_first + only_second
    if n == 0:
        return 1.0
    tail = sum(comb(n, k) for k in range(min(only_first, only_second) + 1)) / 2 ** n
    return min(1.0, 2.0 * tail)


def paired_comparison(outcomes: list[tuple[bool, bool]]) -> dict:
    """Discordant counts and the exact McNemar p-value of (first, second) success pairs on shared scenes."""
    only_first = sum(a and not b for a, b in outcomes)
    only_second = sum(b and not a for a, b in outcomes)
    return {'pairs': len(outcomes), 'only_first': only_first, 'only_second': only_second,
            'both': sum(a and b for a, b in outcomes), 'neither': sum(not a and not b for a, b in outcomes),
            'p_value': exact_mcnemar(only_first, only_second)}
