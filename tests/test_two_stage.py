"""The two-stage bootstrap of the MEE improvement
(unpred.evaluation.two_stage_intervals) and the pairing
of two models' bootstrap resamples (unpred.experiments.two_stage)."""

import numpy as np
import pytest
import scipy.stats

from unpred.evaluation.two_stage_intervals import (
    two_stage_interval,
    two_stage_intervals,
    two_stage_verdict,
)
from unpred.experiments.two_stage import paired_resamples, resample_indices
from unpred.pipeline.stages import FittedReward
from unpred.utils.errors import DataError


def test_without_test_noise_the_interval_is_the_spread_over_training_resamples():
    # Every trajectory of resample b differs by the same s_b: resampling trajectories cannot
    # move the mean, so the interval is exactly the percentile interval of s.
    s = np.random.default_rng(1).normal(0.01, 0.02, size=400)
    d = np.repeat(s[:, None], 30, axis=1)
    out = two_stage_interval(d, seed=3)
    assert out["ci_low"] == pytest.approx(np.percentile(s, 2.5), abs=1e-15)
    assert out["ci_high"] == pytest.approx(np.percentile(s, 97.5), abs=1e-15)
    assert out["share_positive"] == pytest.approx((s > 0).mean())
    assert (out["n"], out["n_resamples"]) == (30, 400)


def test_with_fixed_weights_it_is_the_test_bootstrap():
    # One weight vector repeated: only the trajectories vary, as in the paired bootstrap.
    d = np.random.default_rng(2).normal(0.003, 0.01, size=120)
    out = two_stage_interval(np.tile(d, (4000, 1)), seed=0)
    ref = scipy.stats.bootstrap(
        (d,), np.mean, n_resamples=4000, method="percentile", rng=np.random.default_rng(5)
    ).confidence_interval
    se = d.std() / np.sqrt(d.size)
    assert out["ci_low"] == pytest.approx(ref.low, abs=0.1 * se)
    assert out["ci_high"] == pytest.approx(ref.high, abs=0.1 * se)


def test_training_variability_widens_the_interval_and_is_seeded():
    gen = np.random.default_rng(4)
    d = gen.normal(0.003, 0.01, size=(1, 120))
    shifted = d + gen.normal(0.0, 0.01, size=(500, 1))  # each training resample shifts all
    narrow = two_stage_interval(np.repeat(d, 500, axis=0), seed=0)
    wide = two_stage_interval(shifted, seed=0)
    assert wide["ci_high"] - wide["ci_low"] > 2 * (narrow["ci_high"] - narrow["ci_low"])
    assert two_stage_interval(shifted, seed=0) == wide
    assert two_stage_interval(shifted, seed=1) != wide


def test_the_median_resists_a_few_forked_plans_and_uses_the_same_draws():
    # 95 % of the lane changes gain 1 cm; 5 % switch local optimum and lose 0.5 m. The mean
    # of the differences is negative, the typical lane change's is +1 cm.
    gen = np.random.default_rng(6)
    d = np.where(gen.random((200, 300)) < 0.05, -0.5, 0.01) + gen.normal(0, 0.002, (200, 300))
    mean = two_stage_interval(d, seed=0)
    median = two_stage_interval(d, seed=0, statistic="median")
    assert mean["ci_high"] < 0 < median["ci_low"] and median["ci_high"] < 0.02
    assert (mean["statistic"], median["statistic"]) == ("mean", "median")
    # Without test noise the median of row b is its constant: the interval is that of s.
    s = gen.normal(0.01, 0.02, size=400)
    flat = two_stage_interval(np.repeat(s[:, None], 30, axis=1), seed=3, statistic="median")
    assert flat["ci_low"] == pytest.approx(np.percentile(s, 2.5), abs=1e-15)
    with pytest.raises(DataError, match="statistic"):
        two_stage_interval(d, statistic="mode")


def test_intervals_of_each_statistic_with_the_fitted_weights_point():
    gen = np.random.default_rng(7)
    resampled, fitted = gen.normal(0.0, 0.01, (50, 40)), gen.standard_t(2, 40)
    out = two_stage_intervals(resampled, fitted, seed=2)
    assert set(out) == {"mean", "median"}
    assert out["mean"]["point"] == pytest.approx(fitted.mean())
    assert out["median"]["point"] == pytest.approx(np.median(fitted))
    for name in out:
        expected = two_stage_interval(resampled, seed=2, statistic=name)
        assert {k: out[name][k] for k in expected} == expected


def test_degenerate_and_bad_input():
    assert np.isnan(two_stage_interval(np.zeros((1, 5)))["ci_low"])
    with pytest.raises(DataError, match=r"\(B, N\)"):
        two_stage_interval(np.zeros(5))
    with pytest.raises(DataError, match="non-finite"):
        two_stage_interval(np.array([[0.0, np.nan], [0.0, 1.0]]))
    with pytest.raises(DataError, match="confidence"):
        two_stage_interval(np.zeros((3, 3)), confidence=95)


@pytest.mark.parametrize(
    "low, high, word",
    [(0.1, 0.2, "beats baseline"), (-0.2, -0.1, "baseline beats"), (-0.1, 0.1, "does not differ")],
)
def test_verdict(low, high, word):
    stats = {
        "ci_low": low,
        "ci_high": high,
        "confidence": 0.95,
        "share_positive": 0.5,
        "n_resamples": 10,
        "n": 7,
    }
    text = two_stage_verdict("baseline", "unpredictability", 0.0, stats)
    assert word in text.replace("unpredictability beats", "beats") and "n = 7" in text


def fitted(name, seed=0, n=50, rejected=(), excluded=()):
    boot = {
        "seed": seed,
        "n_demonstrations": n,
        "method": "refit",
        "n_resamples": 6,
        "rejected": [{"resample": r, "status": "failed", "message": ""} for r in rejected],
        "thetas": [[float(i)] for i in range(6 - len(rejected))],
    }
    result = {"excluded": [{"index": i} for i in excluded]}
    return FittedReward(name, None, result, "fp", boot)


def test_resamples_are_paired_by_number_not_position():
    a, b = fitted("a", rejected=(1,)), fitted("b", rejected=(4,))
    assert resample_indices(a.bootstrap) == [0, 2, 3, 4, 5]
    assert paired_resamples(a, b, 10) == ([0, 2, 3, 5], None)
    assert paired_resamples(a, b, 2) == ([0, 2], None)


@pytest.mark.parametrize(
    "other, why",
    [
        (fitted("b", seed=1), "seed"),
        (fitted("b", n=49), "n_demonstrations"),
        (fitted("b", excluded=(3,)), "excluded"),
        (FittedReward("b", None, {}, "fp", None), "no bootstrap"),
    ],
)
def test_unpairable_bootstraps_say_why(other, why):
    shared, reason = paired_resamples(fitted("a"), other, 5)
    assert shared == [] and why in reason
