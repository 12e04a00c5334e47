"""Uncertainty of the IRL weights: Wald and bootstrap intervals against known answers."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest
import torch

from unpred.irl import IRLConfig, IRLResult, fit_irl, laplace_log_likelihood, laplace_value_and_grad
from unpred.irl.sampling import sample_laplace_demonstrations
from unpred.irl.uncertainty import (
    TABLE_COLUMNS,
    BootstrapResult,
    bootstrap_theta,
    format_weights_markdown,
    linearised_bootstrap,
    wald_intervals,
    weight_correlations,
    weight_table,
)
from unpred.reward.features import BASELINE_FEATURES, FEATURE_NAMES
from unpred.utils.errors import ConfigError, DataError

F64 = torch.float64
THETA_STAR = [1.0, 2.0, 0.5]
NAMES3 = ["phi_d", "phi_p", "phi_pz"]


def quadratic_demonstrations(theta_star, n: int, d: int, seed: int, collinear: float = 0.0):
    """Demonstrations drawn around the optimum of a quadratic reward with known weights.

    phi_j(u) = -1/2 (u - mu_n)^T P_nj (u - mu_n), so g_j = -P_nj (u - mu_n), H_j = -P_nj, the
    optimum is u* = mu_n and the Laplace likelihood is the exact Gaussian density: the fit is
    a plain maximum-likelihood estimate with the observed information as its covariance.
    ``collinear`` > 0 makes P_n2 = P_n1 + collinear x (another random matrix): features 1 and 2
    nearly the same. Returns (G (n, p, d), Hs (n, p, d, d)).
    """
    gen = torch.Generator().manual_seed(seed)
    p = len(theta_star)
    X = torch.randn(n, p, d, d, generator=gen, dtype=F64)
    P = X @ X.mT / d + 0.1 * torch.eye(d, dtype=F64)
    if collinear:
        Y = torch.randn(n, d, d, generator=gen, dtype=F64)
        P[:, 2] = P[:, 1] + collinear * (Y @ Y.mT / d)
    mu = torch.randn(n, d, generator=gen, dtype=F64)

    def derivatives(index, actions):
        Pi = P[index]
        return -(Pi @ (actions - mu[index])[:, None, :, None]).squeeze(-1), -Pi

    theta = torch.tensor(theta_star, dtype=F64)
    sample = sample_laplace_demonstrations(mu, theta, derivatives, gen)
    assert sample.redrawn == 0
    return sample.G, sample.Hs


def random_problem(n: int, p: int, d: int, seed: int):
    """G (n, p, d) and negative definite Hs (n, p, d, d) with no structure."""
    gen = torch.Generator().manual_seed(seed)
    G = torch.randn(n, p, d, generator=gen, dtype=F64)
    X = torch.randn(n, p, d, d, generator=gen, dtype=F64)
    return G, -(X @ X.mT) / d


def bound_problem():
    """Weight 2 sits at the bound 0: its gradient points away from every demonstration."""
    G, Hs = random_problem(n=10, p=3, d=5, seed=8)
    G[:, 2] = 20.0 * G[:, 0]
    res = fit_irl(G, Hs, feature_names=NAMES3)
    assert res.converged and res.at_bound == [2], res.message
    return G, Hs, res


@pytest.fixture(scope="module")
def known_answer():
    G, Hs = quadratic_demonstrations(THETA_STAR, n=300, d=4, seed=0)
    res = fit_irl(G, Hs, feature_names=NAMES3)
    assert res.converged, res.message
    boot = bootstrap_theta(G, Hs, IRLConfig(), NAMES3, res.theta, n_resamples=100, seed=0)
    return G, Hs, res, boot


# ------------------------------------------------------------------------- observed information


def test_covariance_is_the_inverse_of_a_finite_difference_hessian_of_the_free_weights():
    G, Hs, res = bound_problem()
    theta = np.array(res.theta)
    free = [0, 1]
    h = 1e-4 * theta[free]

    def total(t: np.ndarray) -> float:
        return float(laplace_log_likelihood(t, G, Hs).sum())

    hess = np.zeros((2, 2))
    for a, i in enumerate(free):
        for b, j in enumerate(free):
            ei, ej = np.eye(3)[i] * h[a], np.eye(3)[j] * h[b]
            hess[a, b] = (
                total(theta + ei + ej)
                - total(theta + ei - ej)
                - total(theta - ei + ej)
                + total(theta - ei - ej)
            ) / (4 * h[a] * h[b])
    cov = np.array([[res.covariance[i][j] for j in free] for i in free], dtype=float)
    np.testing.assert_allclose(cov, np.linalg.inv(-hess), rtol=1e-4)
    assert all(res.covariance[2][j] is None and res.covariance[j][2] is None for j in range(3))
    assert res.standard_errors[:2] == pytest.approx(np.sqrt(np.diag(cov)).tolist(), rel=1e-12)
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["covariance"][0][:2] == pytest.approx(cov[0].tolist(), rel=1e-12)


def test_wald_intervals_contain_the_known_weights(known_answer):
    _, _, res, _ = known_answer
    low, high = wald_intervals(res, 0.95)
    assert np.all(low <= THETA_STAR) and np.all(np.array(THETA_STAR) <= high), (low, high)
    z = 1.959963984540054
    se = np.array(res.standard_errors)
    np.testing.assert_allclose(high - low, 2 * z * se, rtol=1e-12)  # none clipped here


def test_wald_coverage_matches_the_confidence_over_replications():
    # 120 independent known-answer problems x 3 weights: about 95 % of the intervals must hold
    # theta*. Standard errors off by sqrt(2) either way would give ~84 % or ~99.5 %.
    hits = []
    for seed in range(120):
        G, Hs = quadratic_demonstrations(THETA_STAR, n=100, d=4, seed=1000 + seed)
        res = fit_irl(G, Hs)
        assert res.converged, res.message
        low, high = wald_intervals(res, 0.95)
        hits += list((low <= THETA_STAR) & (np.array(THETA_STAR) <= high))
    assert 0.91 <= np.mean(hits) <= 0.985, np.mean(hits)


def test_a_weight_at_the_bound_has_no_wald_interval_and_the_rest_are_clipped_at_zero():
    _, _, res = bound_problem()
    low, high = wald_intervals(res)
    assert math.isnan(low[2]) and math.isnan(high[2])
    assert np.isfinite(low[:2]).all() and (low[:2] >= 0).all() and (high[:2] > res.theta[:2]).all()
    wide = dataclasses.replace(res, standard_errors=[10 * res.theta[0], math.inf, None])
    low, high = wald_intervals(wide)
    assert low[0] == 0.0 and low[1] == 0.0 and high[1] == math.inf


# ---------------------------------------------------------------------------------- bootstrap


def test_bootstrap_standard_errors_agree_with_the_observed_information(known_answer):
    _, _, res, boot = known_answer
    assert boot.n_accepted == 100 and boot.statuses == {"converged": 100}
    # B = 100 resamples estimate an SE to ~7 %; N = 300 demonstrations make both SEs close.
    np.testing.assert_allclose(boot.se, res.standard_errors, rtol=0.2)
    low, high = np.array(boot.low), np.array(boot.high)
    assert np.all(low <= THETA_STAR) and np.all(np.array(THETA_STAR) <= high)
    info_cov = np.array(res.covariance)
    sd = np.sqrt(np.diag(info_cov))
    # Every covariance within 0.3 of the product of the SEs (correlations within 0.3).
    assert (np.abs(np.array(boot.covariance) - info_cov) <= 0.3 * np.outer(sd, sd)).all()
    assert np.allclose(np.diag(boot.correlation), 1.0)


def test_linearised_bootstrap_agrees_with_the_refits_and_the_information(known_answer):
    G, Hs, res, boot = known_answer
    fast = linearised_bootstrap(G, Hs, res, n_resamples=4000, seed=1)
    assert fast.method == "linearised" and fast.n_accepted == 4000
    # One-step resamples estimate the sandwich I^-1 J I^-1 (J = sum_n g_n g_n^T, the scores at
    # theta_hat): exactly, up to the B = 4000 resampling noise of ~2 % on an SE.
    scores = laplace_value_and_grad(res.theta, G, Hs, res.theta_r).grad.numpy()
    info_cov = np.array(res.covariance)
    sandwich = info_cov @ (scores.T @ scores) @ info_cov
    np.testing.assert_allclose(fast.se, np.sqrt(np.diag(sandwich)), rtol=0.05)
    # With a correct model the sandwich is the information (N = 300: within ~10 %), and the
    # refits' SEs (B = 100) agree to their own ~7 % noise.
    np.testing.assert_allclose(fast.se, res.standard_errors, rtol=0.15)
    np.testing.assert_allclose(fast.se, boot.se, rtol=0.25)
    assert np.all(np.array(fast.low) <= THETA_STAR) and np.all(np.array(THETA_STAR) <= fast.high)
    again = linearised_bootstrap(G, Hs, res, n_resamples=4000, seed=1)
    assert again.to_dict() == fast.to_dict()
    assert linearised_bootstrap(G, Hs, res, n_resamples=50, seed=2).thetas != fast.thetas[:50]


def test_linearised_bootstrap_keeps_weights_at_the_bound_at_zero():
    G, Hs, res = bound_problem()
    fast = linearised_bootstrap(G, Hs, res, n_resamples=500, seed=0)
    thetas = fast.theta_array()
    for j in res.at_bound:
        assert (thetas[:, j] == 0).all()
    assert (thetas >= 0).all()


def test_bootstrap_is_reproducible_and_depends_on_the_seed():
    G, Hs, res = bound_problem()
    run = dict(n_resamples=6, confidence=0.9)
    a = bootstrap_theta(G, Hs, IRLConfig(), NAMES3, res.theta, seed=3, **run)
    b = bootstrap_theta(G, Hs, IRLConfig(), NAMES3, res.theta, seed=3, **run)
    c = bootstrap_theta(G, Hs, IRLConfig(), NAMES3, res.theta, seed=4, **run)
    assert a.to_dict() == b.to_dict()
    assert a.thetas != c.thetas
    assert a.n_accepted == 6 and len(a.thetas[0]) == 3 and a.seed == 3
    # The weight at the bound: 0 in some resamples, so its percentile interval starts at 0.
    assert a.low[2] == 0.0 and a.at_bound_fraction[2] > 0
    json.dumps(a.to_dict(), allow_nan=False)


def test_bootstrap_counts_and_leaves_out_failed_refits(monkeypatch):
    import unpred.irl.uncertainty.bootstrap as module

    calls = []

    def flaky_fit(*args, **kwargs):
        res = fit_irl(*args, **kwargs)
        calls.append(args[2].theta_init)
        if len(calls) % 3 == 0:
            return dataclasses.replace(res, status="not_converged")
        return res

    monkeypatch.setattr(module, "fit_irl", flaky_fit)
    G, Hs, res = bound_problem()
    boot = bootstrap_theta(G, Hs, IRLConfig(), NAMES3, res.theta, n_resamples=6, seed=0)
    assert boot.statuses == {"converged": 4, "not_converged": 2}
    assert [r["resample"] for r in boot.rejected] == [2, 5] and boot.n_accepted == 4
    assert calls[0] == pytest.approx(res.theta)  # warm-started at theta_hat


def test_bad_bootstrap_arguments_are_config_errors():
    G, Hs, res = bound_problem()
    with pytest.raises(ConfigError, match="n_resamples"):
        bootstrap_theta(G, Hs, IRLConfig(), NAMES3, res.theta, n_resamples=1)
    with pytest.raises(ConfigError, match="confidence"):
        bootstrap_theta(G, Hs, IRLConfig(), NAMES3, res.theta, confidence=1.0)
    with pytest.raises(ConfigError, match="theta_hat"):
        bootstrap_theta(G, Hs, IRLConfig(), NAMES3, [1.0, -1.0, 0.0])
    with pytest.raises(ConfigError, match="feature names"):
        bootstrap_theta(G, Hs, IRLConfig(), NAMES3[:2], res.theta)


# ------------------------------------------------------------------ correlations and tables


def test_nearly_collinear_features_have_strongly_negative_weight_correlation():
    G, Hs = quadratic_demonstrations([1.0, 1.0, 1.0], n=300, d=4, seed=5, collinear=0.1)
    res = fit_irl(G, Hs, feature_names=NAMES3)
    assert res.converged and res.at_bound == [], res.message
    boot = bootstrap_theta(G, Hs, IRLConfig(), NAMES3, res.theta, n_resamples=40, seed=0)
    corr = weight_correlations(NAMES3, res, boot)
    assert set(corr) == {"phi_p~phi_pz"}
    assert corr["phi_p~phi_pz"]["information"] < -0.9
    assert corr["phi_p~phi_pz"]["bootstrap"] < -0.9
    # The same features drawn independently: no such correlation.
    G, Hs = quadratic_demonstrations([1.0, 1.0, 1.0], n=300, d=4, seed=5)
    independent = weight_correlations(NAMES3, fit_irl(G, Hs, feature_names=NAMES3))
    assert abs(independent["phi_p~phi_pz"]["information"]) < 0.5
    assert math.isnan(independent["phi_p~phi_pz"]["bootstrap"])


def test_weight_table_lines_up_both_intervals(known_answer):
    _, _, res, boot = known_answer
    df = weight_table(NAMES3, res, boot, confidence=0.9)
    assert list(df.columns) == list(TABLE_COLUMNS) and list(df.index) == NAMES3
    low, high = wald_intervals(res, 0.9)
    np.testing.assert_array_equal(df["wald_low"], low)
    # The bootstrap columns follow the table's level, not the level the bootstrap stored.
    assert (df["boot_low"] > np.array(boot.low)).all() and (df["boot_high"] < boot.high).all()
    np.testing.assert_allclose(df["boot_se"], boot.se)
    assert df.attrs["n_accepted"] == 100
    # The same table from the JSON artefacts (None where they had NaN).
    reloaded = weight_table(
        NAMES3,
        IRLResult(**json.loads(json.dumps(res.to_dict()))),
        BootstrapResult.from_dict(json.loads(json.dumps(boot.to_dict(), allow_nan=False))),
        confidence=0.9,
    )
    pd.testing.assert_frame_equal(reloaded, df)
    plain = weight_table(NAMES3, res)
    assert plain[["boot_low", "boot_high", "boot_se"]].isna().all().all()
    with pytest.raises(DataError, match="features"):
        weight_table(["phi_d", "phi_v", "phi_a"], res)


def test_markdown_has_a_table_per_model_with_every_feature_and_correlation():
    tables = {}
    for model, features, seed in [
        ("baseline", BASELINE_FEATURES, 1),
        ("unpredictability", FEATURE_NAMES, 2),
    ]:
        G, Hs = random_problem(n=12, p=len(features), d=4, seed=seed)
        res = fit_irl(G, Hs, feature_names=features)
        boot = bootstrap_theta(G, Hs, IRLConfig(), features, res.theta, n_resamples=3)
        tables[model] = (
            weight_table(features, res, boot),
            weight_correlations(features, res, boot),
        )
    assert tables["baseline"][1] == {}
    assert set(tables["unpredictability"][1]) == {"phi_p~phi_pz", "phi_f~phi_fz"}
    text = format_weights_markdown(tables, "Learned weights")
    assert text.startswith("### Learned weights")
    assert "#### baseline" in text and "#### unpredictability" in text
    for feature in FEATURE_NAMES:
        assert f"| {feature} |" in text
    assert text.count("| phi_d |") == 2
    assert "correlation of the weights of phi_p and phi_pz" in text
    assert "correlation of the weights of phi_f and phi_fz" in text
    assert "Wald 95 % CI" in text and "3 of 3" in text
