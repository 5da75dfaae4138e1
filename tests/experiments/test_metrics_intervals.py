"""The intervals of ``experiments/metrics.py`` (now scipy.stats) against textbook cases and the
values of the hand-written formulas they replaced (recorded before the switch, rtol 1e-12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from riskgame.experiments import metrics as M
from riskgame.experiments.exp_baseline import _bootstrap_rmse_diff

A = [1.002, 1.597, 0.452, -0.781, 0.091, -0.983, 1.12, 3.68, 0.016, -0.241, 1.98, 1.714]
B = [0.253, -0.265, 0.185, 0.548, -0.472, -0.029, -0.751, -0.445, -0.721]
RTOL = 1e-12


def close(got, want):
    assert got == pytest.approx(want, rel=RTOL, abs=1e-15)


def test_wilson_textbook():
    # Newcombe (1998), Stat. Med. 17, 857, Table I: 81/263 -> 0.2553 .. 0.3662; 0/10 -> 0 .. 0.2775
    p, lo, hi = M.proportion_ci(81, 263)
    assert (round(lo, 4), round(hi, 4)) == (0.2553, 0.3662) and p == 81 / 263
    assert (M.proportion_ci(0, 10)[1], round(M.proportion_ci(0, 10)[2], 4)) == (0.0, 0.2775)
    assert M.proportion_ci(10, 10)[2] == 1.0
    assert all(math.isnan(v) for v in M.proportion_ci(0, 0))


@pytest.mark.parametrize("k, n, level, want", [
    (1, 10, 0.95, (0.017876213095072896, 0.4041500267952385)),
    (5, 10, 0.90, (0.2692718211382672, 0.7307281788617328)),
    (3, 7, 0.95, (0.15821985525146975, 0.7495416354723428)),
    (81, 263, 0.90, (0.2633136171884814, 0.35656634960848815)),
    (10, 10, 0.95, (0.7224672001371107, 1.0)),
])
def test_wilson_as_the_hand_formula(k, n, level, want):
    p, lo, hi = M.proportion_ci(k, n, level)
    assert p == k / n
    close((lo, hi), want)


def test_newcombe_difference_textbook():
    # Newcombe (1998), Stat. Med. 17, 873, Table II (a), method 10: 56/70 - 48/80 -> 0.0524 .. 0.3339
    d = M.proportion_diff_ci(56, 70, 48, 80)
    assert d["diff"] == pytest.approx(0.2) and (round(d["low"], 4), round(d["high"], 4)) == (0.0524, 0.3339)
    close((d["low"], d["high"]), (0.05243147240236498, 0.333872654036906))


def test_welch_as_the_hand_formula():
    for level, want in ((0.95, (0.11166520809873937, 1.8732792363457054)),
                        (0.90, (0.26886115993743265, 1.7160832845070122))):
        w = M.welch(A, B, level)
        close((w["diff"], w["low"], w["high"], w["p"]), (0.9924722222222224, *want, 0.029853397065482592))
        assert (w["n_a"], w["n_b"]) == (12, 9)
    w = M.welch([3, 4, 5, 6], [0, 1, 2, 1])
    close((w["low"], w["high"], w["p"]), (1.5446928434389444, 5.455307156561055, 0.0057362536084008715))


def test_welch_by_its_definition():
    """The Welch-Satterthwaite interval written out (an independent route to scipy's)."""
    from scipy.stats import t

    x, y = np.array(A), np.array(B)
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    dof = (va + vb) ** 2 / (va ** 2 / (x.size - 1) + vb ** 2 / (y.size - 1))
    h = t.ppf(0.975, dof) * math.sqrt(va + vb)
    w = M.welch(A, B)
    close((w["low"], w["high"]), (w["diff"] - h, w["diff"] + h))


def test_welch_edge_cases():
    w = M.welch([1.0], [2.0, 3.0])
    assert w["diff"] == -1.5 and math.isnan(w["low"]) and math.isnan(w["p"]) and (w["n_a"], w["n_b"]) == (1, 2)
    assert M.welch([2.0, 2.0], [2.0, 2.0, math.nan]) == {"diff": 0.0, "low": 0.0, "high": 0.0, "p": 1.0,
                                                         "n_a": 2, "n_b": 2}
    assert M.welch([3.0, 3.0], [2.0, 2.0])["p"] == 0.0


def test_mean_ci_as_the_hand_formula():
    m, lo, hi, n = M.mean_ci(A)
    close((m, lo, hi), (0.8039166666666668, -0.03771539139401281, 1.6455487247273464))
    assert n == 12
    close(M.mean_ci(B, 0.99)[:3], (-0.18855555555555556, -0.6971603220921967, 0.3200492109810855))
    assert M.mean_ci([2.0, 2.0, None]) == (2.0, 2.0, 2.0, 2)


def _rms_diff(a, b, axis=-1):
    return np.sqrt(np.mean(a ** 2, axis=axis)) - np.sqrt(np.mean(b ** 2, axis=axis))


def test_paired_bootstrap_is_seeded_and_matches_a_resampling_loop():
    a, b = np.array(A[:9]), np.array(B)
    got = M.paired_bootstrap_ci(_rms_diff, a, b, resamples=2000, seed=0)
    assert got == M.paired_bootstrap_ci(_rms_diff, a, b, resamples=2000, seed=0)
    assert got != M.paired_bootstrap_ci(_rms_diff, a, b, resamples=2000, seed=1)
    # the percentile interval written out: 2000 resamples of the pairs from default_rng(0)
    idx = np.random.default_rng(0).integers(0, a.size, size=(2000, a.size))
    draws = _rms_diff(a[idx], b[idx])
    close((got["diff"], got["low"], got["high"]),
          (float(_rms_diff(a, b)), np.quantile(draws, 0.025), np.quantile(draws, 0.975)))
    # the value of the hand-written bootstrap of exp_baseline before the switch
    close(tuple(_bootstrap_rmse_diff(a, b).values()), (1.0275710520270467, 0.18621270950981356, 1.8390230949445467))


def test_paired_bootstrap_edge_cases():
    one = M.paired_bootstrap_ci(_rms_diff, [3.0], [4.0])
    assert one["diff"] == -1.0 and math.isnan(one["low"]) and math.isnan(one["high"])
    assert math.isnan(M.paired_bootstrap_ci(_rms_diff, [], [])["diff"])
    with pytest.raises(ValueError, match="one 1-D shape"):
        M.paired_bootstrap_ci(_rms_diff, [1.0, 2.0], [1.0])
