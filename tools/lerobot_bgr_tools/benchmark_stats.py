"""The statistics of the benchmark's matched-seed comparison: exact sign test, Wilson intervals, matched pairs."""

from __future__ import annotations

import math


def sign_test(wins: int, losses: int) -> float:
    """Two-sided exact binomial p-value of ``wins`` vs ``losses`` discordant pairs under p = 1/2."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1)) / 2**n
    return min(1.0, 2 * tail)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    if n == 0:
        return 0.0, 1.0
    p, d = k / n, 1 + z * z / n
    mid, half = (p + z * z / (2 * n)) / d, z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return mid - half, mid + half


def matched_pairs(a: list[list[dict]], b: list[list[dict]]) -> dict:
    """Matched-pair comparison of two methods' episodes (``[model seed][episode]``, as in results.json) over
    the same models and start states: which pairs only one of them solved, and the sign test on those."""
    sa = {(m, e["seed"]): e["success"] for m, eps in enumerate(a) for e in eps}
    sb = {(m, e["seed"]): e["success"] for m, eps in enumerate(b) for e in eps}
    if sa.keys() != sb.keys():
        raise ValueError("the two methods were not run on the same models and start states")
    only_a = sorted(list(k) for k in sa if sa[k] and not sb[k])  # [model index, start state]
    only_b = sorted(list(k) for k in sa if sb[k] and not sa[k])
    return {
        "only_a": only_a,
        "only_b": only_b,
        "both": sum(sa[k] and sb[k] for k in sa),
        "neither": sum(not sa[k] and not sb[k] for k in sa),
        "sign_test_p": sign_test(len(only_a), len(only_b)),
    }
