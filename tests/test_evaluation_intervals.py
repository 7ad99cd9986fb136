"""Intervals of the evaluation (ntdm.evaluation.intervals) against known answers."""
import math

import numpy as np
import pytest

from ntdm.evaluation.intervals import bootstrap, mcnemar_exact, paired_difference, wilson


@pytest.mark.parametrize("k, n, lo, hi", [
    (8, 10, 0.4902, 0.9433),  # the textbook 8/10
    (81, 263, 0.2553, 0.3662),  # Newcombe (1998), Stat. Med. 17: 857, Table I, examples (a) and (b)
    (15, 148, 0.0624, 0.1605),
    (0, 10, 0.0, 0.2775),
    (10, 10, 0.7225, 1.0),
])
def test_wilson_interval_against_published_values(k, n, lo, hi):
    got = wilson(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-5)
    assert got[0] <= k / n <= got[1]


def test_wilson_edges_and_bad_input():
    assert wilson(0, 0) is None
    assert wilson(0, 7)[0] == 0.0 and wilson(7, 7)[1] == 1.0  # exactly, not a rounding away
    # z^2 / (n + z^2) is the upper end at 0 / n
    assert wilson(0, 7)[1] == pytest.approx(1.959963984540054 ** 2 / (7 + 1.959963984540054 ** 2))
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson(5, 4)


def test_bootstrap_is_seeded_contains_the_estimate_and_matches_the_normal_width():
    x = np.random.default_rng(3).normal(size=400)
    a, b = bootstrap(x, np.mean, seed=0), bootstrap(x, np.mean, seed=0)
    assert a == b  # seeded: the same numbers again
    assert bootstrap(x, np.mean, seed=1) != a
    assert a[0] < x.mean() < a[1]
    # the mean's interval is about +-1.96 s / sqrt(n) (2000 resamples: a few % of sampling error)
    assert a[1] - a[0] == pytest.approx(2 * 1.96 * x.std() / math.sqrt(400), rel=0.1)
    lo, hi = bootstrap(x, np.median, seed=0)
    assert lo < np.median(x) < hi


def test_bootstrap_shrinks_with_n():
    rng = np.random.default_rng(0)
    widths = []
    for n in (16, 256):
        lo, hi = bootstrap(rng.uniform(size=n), np.median, seed=0)
        widths.append(hi - lo)
    assert widths[1] < widths[0] / 2.5  # 1 / sqrt(n): a factor 4 expected


def test_bootstrap_of_no_or_one_value():
    assert bootstrap([], np.mean) is None
    assert bootstrap([0.25], np.mean) == (0.25, 0.25)


def test_mcnemar_exact_known_values():
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)
    assert mcnemar_exact(5, 1) == pytest.approx(2 * (1 + 6) / 64)
    assert mcnemar_exact(3, 3) == 1.0


def test_paired_difference_of_identical_methods_is_exactly_zero():
    scores = {f"i{k}": bool(k % 3) for k in range(30)}
    d = paired_difference(scores, dict(scores))
    assert d == {"n": 30, "diff": 0.0, "ci": [0.0, 0.0], "better": 0, "worse": 0, "p_mcnemar": 1.0}
    iou = {f"i{k}": k / 30 for k in range(30)}
    assert paired_difference(iou, dict(iou)) == {"n": 30, "diff": 0.0, "ci": [0.0, 0.0]}


def test_paired_difference_counts_discordant_pairs_on_shared_images_only():
    ref = {f"i{k}": k < 16 for k in range(20)}  # right on 16 of 20
    other = {f"i{k}": k < 10 for k in range(20)}  # right on the first 10 of them
    other["extra"] = True  # not scored by the reference: left out
    d = paired_difference(ref, other, seed=0)
    assert d["n"] == 20 and d["diff"] == pytest.approx(0.3)
    assert (d["better"], d["worse"]) == (6, 0) and d["p_mcnemar"] == pytest.approx(2 / 64)
    # no resample can make the reference worse; one without any of the 6 discordant images has
    # probability (14/20)^20 < 0.1 %, so the 2.5 % quantile is above 0
    assert 0.0 < d["ci"][0] < 0.3 < d["ci"][1] <= 0.6
    assert paired_difference(ref, {"other": True}) is None
    # pairing, not two independent samples: the interval is narrower than the unpaired one
    unpaired = np.hypot(*(1.96 * math.sqrt(p * (1 - p) / 20) for p in (0.8, 0.5)))
    assert d["ci"][1] - d["ci"][0] < 2 * unpaired
