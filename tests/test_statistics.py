"""Paired bootstrap interval and Wilcoxon test of the MEE differences."""

import numpy as np
import pytest
import scipy.stats
import torch

from unpred.evaluation.statistics import paired_statistics
from unpred.utils.errors import DataError


def test_constant_improvement_is_certain():
    w = torch.linspace(2.0, 4.0, 30, dtype=torch.float64)
    out = paired_statistics(w, w - 0.5)
    assert out["mean_diff"] == pytest.approx(0.5)
    assert out["ci_low"] == pytest.approx(0.5) and out["ci_high"] == pytest.approx(0.5)
    assert out["improvement_pct"] == pytest.approx(100 * 0.5 / 3.0)
    assert out["wilcoxon_p"] < 1e-5 and out["ci_above_zero"]


def test_interval_matches_a_hand_rolled_percentile_bootstrap_and_covers_zero_for_noise():
    rng = np.random.default_rng(1)
    d = rng.normal(0.0, 1.0, 200)
    w = torch.tensor(5.0 + rng.random(200))
    out = paired_statistics(w, w - torch.tensor(d), n_resamples=4000, seed=3)
    means = rng.choice(d, size=(20000, d.size)).mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    assert out["ci_low"] == pytest.approx(lo, abs=0.03) and out["ci_high"] == pytest.approx(
        hi, abs=0.03
    )
    assert out["ci_low"] < 0 < out["ci_high"] and not out["ci_above_zero"]
    assert out["wilcoxon_p"] == pytest.approx(scipy.stats.wilcoxon(d).pvalue)


def test_seed_fixes_the_interval_and_zero_differences_give_p_one():
    rng = np.random.default_rng(0)
    w, wplus = torch.tensor(rng.random(50) + 2), torch.tensor(rng.random(50) + 2)
    assert paired_statistics(w, wplus, seed=7) == paired_statistics(w, wplus, seed=7)
    same = paired_statistics(w, w)
    assert same["wilcoxon_p"] == 1.0 and same["ci_low"] == same["ci_high"] == 0.0


def test_shape_mismatch_is_refused():
    with pytest.raises(DataError, match="paired"):
        paired_statistics(torch.ones(3), torch.ones(4))


def test_paired_table_has_a_pooled_row_and_markdown():
    from unpred.evaluation.statistics import format_paired_markdown, paired_table

    w1, w2 = torch.full((10,), 3.0, dtype=torch.float64), torch.full((5,), 2.0, dtype=torch.float64)
    df = paired_table({"a t0": (w1, w1 - 0.3), "a t1": (w2, w2 - 0.1)}, n_resamples=500)
    assert df["dataset"].tolist() == ["a t0", "a t1", "pooled"]
    assert df["n"].tolist() == [10, 5, 15]
    assert df["mean_diff"].iloc[-1] == pytest.approx((10 * 0.3 + 5 * 0.1) / 15)
    text = format_paired_markdown(df, "Paired")
    assert "| pooled | 15 |" in text and "95 % bootstrap CI" in text


def test_comparisons_and_verdicts_name_the_better_model():
    from unpred.evaluation.statistics import (
        comparison_table,
        format_comparisons_markdown,
        verdict,
    )

    gen = torch.Generator().manual_seed(0)
    w = 2.0 + torch.rand(80, generator=gen, dtype=torch.float64)
    per_dataset = {
        "a": {"baseline": w[:40], "aware": w[:40] - 0.1, "placebo": w[:40] + 0.0},
        "b": {"baseline": w[40:], "aware": w[40:] - 0.1, "placebo": w[40:] + 0.0},
    }
    pairs = [("baseline", "aware"), ("placebo", "aware"), ("aware", "placebo")]
    df = comparison_table(per_dataset, pairs, n_resamples=500, seed=0)
    assert len(df) == 3 * 3 and set(df["comparison"]) == {
        "baseline - aware",
        "placebo - aware",
        "aware - placebo",
    }
    pooled = df[(df["dataset"] == "pooled") & (df["model_a"] == "baseline")].iloc[0]
    assert pooled["mean_diff"] == pytest.approx(0.1) and pooled["n"] == 80
    assert verdict(df, "baseline", "aware").startswith("aware beats baseline significantly")
    assert verdict(df, "aware", "placebo").startswith("aware beats placebo significantly")
    # Identical plans: no difference.
    same = {k: {"x": v["baseline"], "y": v["baseline"].clone()} for k, v in per_dataset.items()}
    flat = comparison_table(same, [("x", "y")], n_resamples=200)
    assert verdict(flat, "x", "y").startswith("y does not differ significantly from x")
    text = format_comparisons_markdown(df, "T", [verdict(df, "placebo", "aware")])
    assert "mean MEE_placebo - MEE_aware (m)" in text and "- aware beats placebo" in text
    with pytest.raises(DataError):
        verdict(df, "aware", "baseline")
