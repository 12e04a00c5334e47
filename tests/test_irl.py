"""Laplace-approximation IRL: derivatives by finite differences, known answers, edge cases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from scenario_factory import lane_change_batch
from torch.func import hessian, jacrev, vmap

from unpred.irl import (
    IRLConfig,
    best_scale,
    fit_irl,
    laplace_hessian,
    laplace_log_likelihood,
    laplace_value_and_grad,
    null_direction,
    smallest_regulariser,
)
from unpred.irl.bounded import Penalty
from unpred.irl.likelihood import cholesky_factor, combine, laplace_derivatives, laplace_point
from unpred.irl.newton import _line_search, box_newton_step
from unpred.irl.regulariser import smallest_shift
from unpred.irl.sampling import sample_laplace_demonstrations
from unpred.planning.planner import PlannerConfig, plan
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import FEATURE_NAMES, FeatureConfig, FeatureNormaliser, compute_features
from unpred.reward.linear import LinearReward
from unpred.utils.errors import ConfigError, DataError
from unpred.utils.options import build

F64 = torch.float64


def random_problem(n: int = 6, p: int = 3, d: int = 5, seed: int = 0, rank: int | None = None):
    """G (n, p, d) and negative semidefinite Hs (n, p, d, d)."""
    gen = torch.Generator().manual_seed(seed)
    G = torch.randn(n, p, d, generator=gen, dtype=F64)
    X = torch.randn(n, p, d, rank or d, generator=gen, dtype=F64)
    return G, -(X @ X.mT) / d


def central_difference(fn, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """d fn / dx by central differences; fn returns an array."""
    cols = []
    for j in range(len(x)):
        e = np.zeros_like(x)
        e[j] = h
        cols.append((np.asarray(fn(x + e)) - np.asarray(fn(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


# ------------------------------------------------------------------------------ likelihood


def test_quadratic_reward_gives_the_exact_gaussian_log_density():
    # R(u) = -1/2 (u - mu)^T P (u - mu) = theta . phi with phi_j = -1/2 (u - mu)^T P_j (u - mu):
    # g = -P (u - mu), H = -P, and L is log N(u; mu, P^-1) exactly.
    gen = torch.Generator().manual_seed(1)
    d, p, n = 6, 3, 4
    X = torch.randn(p, d, d, generator=gen, dtype=F64)
    P_j = X @ X.mT + 0.1 * torch.eye(d, dtype=F64)
    theta = torch.tensor([0.7, 1.3, 0.4], dtype=F64)
    mu = torch.randn(n, d, generator=gen, dtype=F64)
    u = mu + torch.randn(n, d, generator=gen, dtype=F64)
    G = -torch.einsum("pij,nj->npi", P_j, u - mu)
    Hs = -P_j.expand(n, p, d, d)
    P = torch.einsum("p,pij->ij", theta, P_j)
    exact = torch.distributions.MultivariateNormal(mu, precision_matrix=P).log_prob(u)
    torch.testing.assert_close(laplace_log_likelihood(theta, G, Hs), exact, rtol=1e-12, atol=1e-10)
    torch.testing.assert_close(laplace_value_and_grad(theta, G, Hs).value, exact)


def test_closed_form_gradient_matches_autograd_and_finite_differences():
    G, Hs = random_problem(seed=2)
    theta = np.array([0.8, 0.5, 1.7])
    r = 0.3
    ev = laplace_value_and_grad(theta, G, Hs, r)
    fd = central_difference(lambda t: laplace_log_likelihood(t, G, Hs, r).numpy(), theta)
    np.testing.assert_allclose(ev.grad.numpy(), fd, rtol=1e-6, atol=1e-7)
    fd_r = central_difference(
        lambda x: laplace_log_likelihood(theta, G, Hs, float(x[0])).numpy(), np.array([r])
    )[:, 0]
    np.testing.assert_allclose(ev.grad_r.numpy(), fd_r, rtol=1e-6, atol=1e-7)
    t = torch.tensor(theta, requires_grad=True)
    rr = torch.tensor(r, dtype=F64, requires_grad=True)
    laplace_log_likelihood(t, G, Hs, rr).sum().backward()
    torch.testing.assert_close(t.grad, ev.grad.sum(0))
    torch.testing.assert_close(rr.grad, ev.grad_r.sum())


def test_hessian_in_theta_and_theta_r_matches_finite_differences_and_is_nsd():
    G, Hs = random_problem(n=5, seed=3)
    x = np.array([0.9, 0.4, 1.1, 0.2])  # theta, theta_r

    def total_grad(z: np.ndarray) -> np.ndarray:
        ev = laplace_value_and_grad(z[:3], G, Hs, float(z[3]))
        return np.append(ev.grad.sum(0).numpy(), float(ev.grad_r.sum()))

    H = laplace_hessian(x[:3], G, Hs, float(x[3]), chunk=2).numpy()
    np.testing.assert_allclose(H, central_difference(total_grad, x), rtol=1e-6, atol=1e-6)
    assert np.linalg.eigvalsh(H).max() < 0  # concave


def test_failed_cholesky_is_reported_per_demonstration():
    G, Hs = random_problem(n=4, seed=4)
    Hs[2, 0] = -Hs[2, 0] * 50.0  # strongly convex in feature 0 for demonstration 2 only
    theta = np.ones(3)
    ev = laplace_value_and_grad(theta, G, Hs)
    assert ev.ok.tolist() == [True, True, False, True]
    values = laplace_log_likelihood(theta, G, Hs)
    assert torch.isinf(values[2]) and values[2] < 0
    assert torch.isfinite(values[[0, 1, 3]]).all()
    assert torch.equal(ev.grad[2], torch.zeros(3))


def test_smallest_regulariser_brackets_the_exact_eigenvalue():
    G, Hs = random_problem(n=5, seed=5)
    Hs[1, 0] = -Hs[1, 0] * 20.0
    theta = np.array([1.0, 0.5, 0.5])
    r = smallest_regulariser(theta, G, Hs, rel_tol=1e-4)
    H = torch.einsum("p,npij->nij", torch.tensor(theta), Hs)
    exact = float(torch.linalg.eigvalsh(H).max())  # smallest r with -H + r I > 0
    assert exact > 0
    assert exact <= r <= exact * (1 + 2e-4)
    assert smallest_regulariser(np.array([0.0, 1.0, 1.0]), G[[0]], Hs[[0]]) == 0.0


def test_fused_derivatives_split_the_hessian_and_match_finite_differences():
    G, Hs = random_problem(n=5, seed=21)
    x = np.array([0.9, 0.4, 1.1, 0.2])  # theta, theta_r

    def logdet_half(z: np.ndarray) -> float:
        _, A = combine(torch.tensor(z[:3]), G, Hs, float(z[3]))
        return 0.5 * float(torch.logdet(A).sum())

    def logdet_grad(z: np.ndarray) -> np.ndarray:
        ev = laplace_derivatives(laplace_point(z[:3], G, Hs, float(z[3])), G, Hs, "fractional")
        return ev.grad_logdet.numpy()

    point = laplace_point(x[:3], G, Hs, float(x[3]), chunk=2)
    full = laplace_derivatives(point, G, Hs, "full", chunk=2)
    fractional = laplace_derivatives(point, G, Hs, "fractional", chunk=3)
    none = laplace_derivatives(point, G, Hs, "none")
    reference = laplace_value_and_grad(x[:3], G, Hs, float(x[3]))
    for ev in (full, fractional, none):
        torch.testing.assert_close(ev.grad, reference.grad)
        torch.testing.assert_close(ev.grad_r, reference.grad_r)
        torch.testing.assert_close(ev.value, reference.value)
    assert none.hessian_fractional is None and fractional.hessian_logdet is None
    torch.testing.assert_close(fractional.hessian_fractional, full.hessian_fractional)
    torch.testing.assert_close(full.grad_logdet, fractional.grad_logdet)
    fd = central_difference(lambda z: np.array([logdet_half(z)]), x)[0]
    np.testing.assert_allclose(full.grad_logdet.numpy(), fd, rtol=1e-6, atol=1e-7)
    fd = central_difference(logdet_grad, x)
    np.testing.assert_allclose(full.hessian_logdet.numpy(), fd, rtol=1e-6, atol=1e-6)
    # The first term is minus a Gram matrix, like the whole Hessian.
    assert np.linalg.eigvalsh(full.hessian_fractional.numpy()).max() <= 1e-12


def test_laplace_point_scaled_is_the_point_at_the_scaled_theta():
    G, Hs = random_problem(n=6, seed=22)
    Hs[2, 0] = -Hs[2, 0] * 50.0  # one demonstration not negative definite
    theta = np.array([0.8, 0.5, 1.7])
    scaled = laplace_point(theta, G, Hs).scaled(2.5)
    direct = laplace_point(2.5 * theta, G, Hs)
    assert scaled.ok.tolist() == direct.ok.tolist() == [True, True, False, True, True, True]
    torch.testing.assert_close(scaled.value, direct.value)
    torch.testing.assert_close(scaled.a[direct.ok], direct.a[direct.ok])
    torch.testing.assert_close(scaled.L[direct.ok], direct.L[direct.ok])


def test_smallest_shift_finds_what_doubling_one_at_a_time_finds():
    G, Hs = random_problem(n=9, seed=23)
    Hs[[1, 4, 7], 0] *= -30.0
    _, A = combine(torch.tensor([1.0, 0.5, 0.5], dtype=F64), G, Hs)
    A = A[~cholesky_factor(A)[1]]
    assert len(A) == 3
    eye = torch.eye(A.shape[-1], dtype=F64)

    def doubling(B: torch.Tensor, rel_tol: float = 1e-3) -> float:
        scale = float(torch.diagonal(B, dim1=-2, dim2=-1).abs().mean())
        lo, hi = 0.0, 1e-8 * scale
        while not bool(cholesky_factor(B + hi * eye)[1].all()):
            B = B[~cholesky_factor(B + hi * eye)[1]]
            lo, hi = hi, 2.0 * hi
        while hi - lo > rel_tol * hi:
            mid = 0.5 * (lo + hi)
            ok = cholesky_factor(B + mid * eye)[1]
            if bool(ok.all()):
                hi = mid
            else:
                B, lo = B[~ok], mid
        return hi

    for rel_tol in (1e-3, 1e-6):
        assert smallest_shift(A, rel_tol) == doubling(A, rel_tol)
    with pytest.raises(DataError, match="makes every -H positive definite"):
        smallest_shift(A, max_doublings=3)


@pytest.mark.parametrize("seed", range(6))
def test_box_newton_step_solves_the_bounded_quadratic(seed):
    # Known answer by enumeration: the maximiser of g.d - 1/2 d^T P d over d >= lower is, for
    # some set F of free variables, the unconstrained one on F with the others at the bound.
    rng = np.random.default_rng(seed)
    q = 5
    X = rng.normal(size=(q, q)) * np.array([1.0, 10.0, 0.1, 3.0, 1.0])
    P = X @ X.T + 0.1 * np.eye(q)
    g = rng.normal(size=q) * 5
    lower = -np.abs(rng.normal(size=q))
    lower[rng.random(q) < 0.4] = 0.0  # variables at their bound
    best, best_value = None, -np.inf
    for mask in range(2**q):
        free = np.array([(mask >> j) & 1 for j in range(q)], dtype=bool)
        d = lower.copy()
        if free.any():
            rhs = g[free] - P[np.ix_(free, ~free)] @ lower[~free]
            d[free] = np.linalg.solve(P[np.ix_(free, free)], rhs)
        if (d >= lower - 1e-12).all():
            value = g @ d - 0.5 * d @ P @ d
            if value > best_value:
                best, best_value = d, value
    d = box_newton_step(P, g, lower)
    assert (d >= lower - 1e-12).all()
    np.testing.assert_allclose(d, best, rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------------- fitting


def test_one_feature_fit_has_the_closed_form_optimum_and_standard_error():
    # p = 1: L(theta) = -theta/2 sum q_n + N D/2 log theta + const, so theta_hat = N D / sum q_n
    # and -d2L/dtheta2 = N D / (2 theta^2): SE = theta_hat sqrt(2 / (N D)).
    G, Hs = random_problem(n=7, p=1, d=4, seed=6)
    q = sum(float(G[i, 0] @ torch.linalg.solve(-Hs[i, 0], G[i, 0])) for i in range(7))
    theta_hat = 7 * 4 / q
    res = fit_irl(G, Hs)
    assert res.converged, res.message
    assert res.theta[0] == pytest.approx(theta_hat, rel=1e-7)
    assert res.standard_errors[0] == pytest.approx(theta_hat * math.sqrt(2 / 28), rel=1e-6)
    assert res.theta_r == 0 and res.regularisation == "none needed"


def test_two_starts_reach_the_same_optimum_with_small_kkt_residual():
    G, Hs = random_problem(n=12, p=4, d=6, seed=7)
    a = fit_irl(G, Hs, IRLConfig(theta_init=[1.0, 1.0, 1.0, 1.0]))
    b = fit_irl(G, Hs, IRLConfig(theta_init=[5.0, 0.1, 0.0, 2.0]))
    assert a.converged and b.converged, (a.message, b.message)
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-5, atol=1e-8 * max(a.theta))
    assert a.log_likelihood == pytest.approx(b.log_likelihood, rel=1e-10)
    assert a.kkt_residual_scaled < 1e-5
    ev = laplace_value_and_grad(a.theta, G, Hs)
    # No feasible step increases the likelihood: free weights have zero gradient, bound ones <= 0.
    grad = ev.grad.sum(0).numpy()
    for j, t in enumerate(a.theta):
        assert (abs(grad[j]) * t if t > 0 else grad[j]) < 1e-4 * len(G)


def test_active_bound_is_held_exactly_and_has_no_standard_error():
    G, Hs = random_problem(n=10, p=3, d=5, seed=8)
    # Feature 2's gradient points away from every demonstration (g_2 = -5 A^-1-scale): any
    # weight on it lowers the likelihood, so the optimum sits on theta_2 = 0.
    G[:, 2] = 20.0 * G[:, 0]
    res = fit_irl(G, Hs)
    assert res.converged, res.message
    assert res.theta[2] == 0.0
    assert res.at_bound == [2] and res.standard_errors[2] is None
    assert all(res.standard_errors[j] > 0 for j in (0, 1))
    assert res.kkt_residual_scaled < 1e-5


def test_augmented_lagrangian_drives_theta_r_to_zero():
    G, Hs = random_problem(n=8, p=3, d=5, seed=9)
    # Feature 2 is convex for two demonstrations, so the all-ones start is not negative definite
    # there; the data still prefer a small weight on it at which everything is negative definite.
    Hs[[1, 4], 2] = -3.0 * Hs[[1, 4], 2]
    G[:, 2] *= 0.1
    res = fit_irl(G, Hs)
    assert res.n_regularised_initial == 2
    assert res.regularisation == "augmented_lagrangian" and res.theta_r_initial > 0
    assert res.theta_r == 0.0 and res.n_not_negative_definite == 0
    assert res.converged, res.message
    # The same optimum as a fit started inside the negative-definite region, without theta_r.
    direct = fit_irl(G, Hs, IRLConfig(regularisation="fixed", theta_init=[1.0, 1.0, 0.0]))
    np.testing.assert_allclose(res.theta, direct.theta, rtol=1e-5, atol=1e-7)
    assert direct.regularisation == "fixed" and direct.theta_r == 0.0
    assert {h["outer"] for h in res.history} >= {1}


@pytest.mark.parametrize("solver", ["newton", "lbfgsb"])
def test_demonstrations_that_are_never_jointly_negative_definite_keep_theta_r(solver):
    # D = 1: demonstration 0 is negative definite only for theta_0 > 2 theta_1, demonstration
    # 1 only for theta_1 > 2 theta_0; each can be, both never (except theta = 0).
    G = torch.tensor([[[1.0], [0.5]], [[0.5], [1.0]]], dtype=F64)
    Hs = torch.tensor([[[[-1.0]], [[2.0]]], [[[2.0]], [[-1.0]]]], dtype=F64)
    res = fit_irl(G, Hs, IRLConfig(solver=solver, al_max_outer=8))
    assert res.excluded == [] and res.n_used == 2
    assert res.status == "regularised", res.message
    assert res.theta_r > 0 and res.n_not_negative_definite >= 1
    assert "could not be driven to 0" in res.message and "collinear" not in res.message


def test_fixed_regulariser_that_cannot_start_is_a_config_error():
    G, Hs = random_problem(n=4, seed=10)
    Hs[0, 0] = -Hs[0, 0] * 50.0
    with pytest.raises(ConfigError, match="not negative definite at the start"):
        fit_irl(G, Hs, IRLConfig(regularisation="fixed", theta_r=0.0))
    res = fit_irl(G, Hs, IRLConfig(regularisation="fixed", theta_r=1e3))
    assert res.theta_r == 1e3 and res.regularisation == "fixed"


def _comparison_problem(case: str):
    """G, Hs and the IRLConfig fields of one known-answer problem of this file."""
    if case == "interior":
        return (*random_problem(n=12, p=4, d=6, seed=7), {})
    if case == "active_bound":  # test_active_bound_is_held_exactly_and_has_no_standard_error
        G, Hs = random_problem(n=10, p=3, d=5, seed=8)
        G[:, 2] = 20.0 * G[:, 0]
        return G, Hs, {}
    if case == "regulariser":  # test_augmented_lagrangian_drives_theta_r_to_zero
        G, Hs = random_problem(n=8, p=3, d=5, seed=9)
        Hs[[1, 4], 2] = -3.0 * Hs[[1, 4], 2]
        G[:, 2] *= 0.1
        return G, Hs, {}
    if case == "fixed_theta_r":
        fixed = {"regularisation": "fixed", "theta_r": 0.5}
        return (*random_problem(n=10, p=3, d=5, seed=10), fixed)
    theta_star = 100.0 * torch.tensor([1.0, 2.0, 0.5, 1.0, 0.5], dtype=F64)
    sample = _synthetic_demonstrations(5, 50, d=60, theta=theta_star, seed=25)
    return sample.G, sample.Hs, {}


@pytest.mark.parametrize(
    "case", ["interior", "active_bound", "regulariser", "fixed_theta_r", "non_quadratic"]
)
def test_newton_and_lbfgsb_solvers_reach_the_same_optimum(case):
    G, Hs, fields = _comparison_problem(case)
    new = fit_irl(G, Hs, IRLConfig(solver="newton", **fields))
    old = fit_irl(G, Hs, IRLConfig(solver="lbfgsb", **fields))
    assert new.status == old.status == "converged", (new.message, old.message)
    assert (new.solver, old.solver) == ("newton", "lbfgsb")
    assert "Newton iterations" in new.message and "L-BFGS-B iterations" in old.message
    scale = max(old.theta)
    np.testing.assert_allclose(new.theta, old.theta, rtol=1e-6, atol=1e-6 * scale)
    assert new.log_likelihood == pytest.approx(old.log_likelihood, rel=1e-10, abs=1e-9)
    assert new.at_bound == old.at_bound
    for field in ("regularisation", "theta_r", "theta_r_initial", "n_regularised_initial"):
        assert getattr(new, field) == getattr(old, field), field
    assert new.n_not_negative_definite == old.n_not_negative_definite == 0
    assert new.kkt_residual_scaled < 1e-5 and old.kkt_residual_scaled < 1e-5
    for a, b in zip(new.standard_errors, old.standard_errors, strict=True):
        assert (a is None and b is None) or a == pytest.approx(b, rel=1e-5)
    if case == "active_bound":
        assert new.theta[2] == 0.0 and new.at_bound == [2]
    if case == "regulariser":
        assert new.theta_r_initial > 0 and new.outer_iterations >= 1
        # More Newton steps per augmented-Lagrangian round: another path, the same optimum.
        longer = fit_irl(G, Hs, IRLConfig(solver="newton", al_newton_steps=4))
        np.testing.assert_allclose(longer.theta, old.theta, rtol=1e-6, atol=1e-6 * scale)
    assert new.newton_steps == 0  # no polish after Newton


def test_bad_demonstrations_are_excluded_and_counted():
    G, Hs = random_problem(n=8, seed=11)
    G[3, 1, 2] = math.nan
    Hs[5] = -Hs[5]  # every feature convex: no theta >= 0 makes it negative definite
    res = fit_irl(G, Hs)
    assert res.n_total == 8 and res.n_used == 6
    assert [e["index"] for e in res.excluded] == [3, 5]
    assert "non-finite" in res.excluded[0]["reason"]
    assert "never negative definite" in res.excluded[1]["reason"]
    assert res.converged and all(math.isfinite(t) for t in res.theta)
    keep = [0, 1, 2, 4, 6, 7]
    np.testing.assert_allclose(res.theta, fit_irl(G[keep], Hs[keep]).theta, rtol=1e-6)


@pytest.mark.parametrize("case", ["all_zero", "one_feature_zero", "cancelling", "nearly_exact"])
def test_exactly_optimal_demonstrations_are_reported_unbounded(case):
    G, Hs = random_problem(n=6, seed=12)
    if case == "all_zero":
        G.zero_()
    elif case == "one_feature_zero":
        G[:, 1] = 0.0  # its weight can grow without bound: Hessian only, no gradient
    elif case == "cancelling":
        G[:, 1] = 3.0 * G[:, 0]
        G[:, 2] = -G[:, 0]  # theta_0 + 3 theta_1 = theta_2 cancels the gradient everywhere
    else:
        G *= 1e-9  # optimal up to rounding of a planner
    res = fit_irl(G, Hs)
    assert res.status == "unbounded_in_scale", res.message
    assert res.log_likelihood == math.inf
    assert np.linalg.norm(res.theta) == pytest.approx(1.0)
    if case == "one_feature_zero":
        np.testing.assert_allclose(res.theta, [0.0, 1.0, 0.0])
    if case == "cancelling":
        assert min(res.theta) >= 0 and res.theta[0] + 3 * res.theta[1] == pytest.approx(
            res.theta[2], abs=1e-6
        )
    json.dumps(res.to_dict(), allow_nan=False)


def test_a_direction_with_neither_gradient_nor_hessian_is_not_unbounded():
    G, Hs = random_problem(n=6, seed=13)
    G[:, 1], Hs[:, 1] = 0.0, 0.0  # a feature that never varies: flat, not unbounded
    assert null_direction(G, Hs) is None


def test_collinear_features_are_flagged():
    G, Hs = random_problem(n=10, p=3, d=5, seed=14)
    gen = torch.Generator().manual_seed(0)
    G[:, 2] = G[:, 1] + 1e-3 * torch.randn(G[:, 1].shape, generator=gen, dtype=F64)
    Hs[:, 2] = Hs[:, 1]
    res = fit_irl(G, Hs, feature_names=["phi_d", "phi_p", "phi_pz"])
    assert res.collinearity_warning
    assert [(i, j) for i, j, _ in res.collinear] == [(1, 2)]
    assert "phi_p~phi_pz" in res.message
    clean = fit_irl(*random_problem(n=10, p=3, d=5, seed=14))
    assert not clean.collinearity_warning and clean.collinear == []


def test_history_callback_and_json_round_trip():
    G, Hs = random_problem(n=6, seed=15)
    seen = []
    res = fit_irl(G, Hs, callback=seen.append)
    assert seen == res.history and len(seen) == res.iterations > 0
    lls = [h["log_likelihood"] for h in seen]
    assert lls[-1] == pytest.approx(res.log_likelihood, rel=1e-9)
    assert lls[-1] >= lls[0]
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["theta"] == res.theta and d["status"] == "converged"


def test_input_errors_name_what_is_wrong():
    G, Hs = random_problem(n=3, seed=16)
    with pytest.raises(DataError, match="Hs must be"):
        fit_irl(G, Hs[:, :2])
    Hs[1, 2, 0, 1] += 1.0
    with pytest.raises(DataError, match=r"row 2, column 'phi_v'.*not symmetric"):
        fit_irl(G, Hs, feature_names=["phi_d", "phi_a", "phi_v"])
    with pytest.raises(ConfigError, match="regularisation"):
        IRLConfig(regularisation="levine")
    with pytest.raises(ConfigError, match="irl.solver"):
        IRLConfig(solver="slsqp")
    with pytest.raises(ConfigError, match="irl.newton_tol"):
        IRLConfig(newton_tol=0.0)
    with pytest.raises(ConfigError, match="irl.al_newton_steps"):
        IRLConfig(al_newton_steps=0)
    with pytest.raises(ConfigError, match="theta_init"):
        fit_irl(G, Hs, IRLConfig(theta_init=[1.0, 1.0]))
    with pytest.raises(ConfigError, match="irl.regularization: Key .regularization. not in"):
        build(IRLConfig, {"regularization": "fixed"}, "irl")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_runs_on_cuda_like_on_cpu():
    G, Hs = random_problem(n=10, p=3, d=5, seed=17)
    cpu = fit_irl(G, Hs)
    gpu = fit_irl(G.cuda(), Hs.cuda())
    np.testing.assert_allclose(gpu.theta, cpu.theta, rtol=1e-6)
    ev = laplace_value_and_grad(cpu.theta, G.cuda(), Hs.cuda(), 0.1)
    assert ev.value.device.type == "cuda"


# ---------------------------------------------------------------- Laplace samples, known answer


def test_sampler_draws_the_laplace_gaussian():
    # Quadratic reward: the draws must have mean u* and covariance (-H)^-1.
    d, n = 3, 20000
    gen = torch.Generator().manual_seed(18)
    X = torch.randn(d, d, generator=gen, dtype=F64)
    P = X @ X.mT + torch.eye(d, dtype=F64)
    u_star = torch.tensor([1.0, -2.0, 0.5], dtype=F64).expand(n, d).clone()

    def derivatives(index, actions):
        G = -((actions - u_star[index]) @ P)[:, None]
        return G, -P.expand(len(index), 1, d, d)

    s = sample_laplace_demonstrations(u_star, torch.ones(1, dtype=F64), derivatives, gen)
    assert s.redrawn == 0 and bool(s.negative_definite.all())
    torch.testing.assert_close(s.actions.mean(0), u_star[0], atol=0.03, rtol=0)
    cov = torch.cov(s.actions.T)
    torch.testing.assert_close(cov, torch.linalg.inv(P), atol=0.03 * float(cov.abs().max()), rtol=0)
    # Derivatives at u* handed in are used in place of a second evaluation there.
    index = torch.arange(n)
    again = sample_laplace_demonstrations(
        u_star,
        torch.ones(1, dtype=F64),
        derivatives,
        torch.Generator().manual_seed(18),
        at_optimum=derivatives(index, u_star),
    )
    fresh = sample_laplace_demonstrations(
        u_star, torch.ones(1, dtype=F64), derivatives, torch.Generator().manual_seed(18)
    )
    assert torch.equal(again.actions, fresh.actions)


def test_sampler_redraws_where_the_hessian_is_not_negative_definite():
    # phi_1 = -exp(-|u - e|^2 / 2) is convex near e; with theta_1 > theta_0 the reward is not
    # concave around e, which lies within the spread of the samples.
    d, n = 2, 400
    gen = torch.Generator().manual_seed(19)
    e = torch.tensor([1.5, 0.0], dtype=F64)

    def phi(u):
        return torch.stack([-0.5 * (u * u).sum(), -torch.exp(-0.5 * ((u - e) ** 2).sum())])

    jac, hes = vmap(jacrev(phi)), vmap(hessian(phi))
    theta = torch.tensor([1.0, 3.0], dtype=F64)
    u = torch.zeros(n, d, dtype=F64)
    for _ in range(50):  # Newton to the optimum (the same for every scenario)
        g = torch.einsum("p,npd->nd", theta, jac(u))
        u = u - torch.linalg.solve(torch.einsum("p,npij->nij", theta, hes(u)), g)
    s = sample_laplace_demonstrations(u, theta, lambda i, a: (jac(a), hes(a)), gen)
    assert s.redrawn > 0 and bool(s.negative_definite.all())
    H = torch.einsum("p,npij->nij", theta, s.Hs)
    assert float(torch.linalg.eigvalsh(H).max()) < 0
    torch.testing.assert_close(s.G, jac(s.actions))


def _synthetic_features(u, c, b, w, e, f, h):
    """Seven concave-or-nearly features of u (D,), non-quadratic except 0 and 3: (7,)."""
    d = u.shape[0]
    du = u[1:] - u[:-1]
    return torch.stack(
        [
            -((u - c) ** 2).sum() / d,
            -torch.log(torch.cosh(u - b)).sum() / d,
            -torch.exp(w @ u / math.sqrt(d)),
            -(du**2).sum(),
            -torch.exp(-((u - e) ** 2)).sum() / d,  # convex near e, like a TTC penalty
            -((((u - f) ** 2).sum() / d) ** 2),
            -torch.nn.functional.softplus(-(u - h)).sum() / d,
        ]
    )


def _synthetic_demonstrations(p: int, n: int, d: int, theta: torch.Tensor, seed: int):
    gen = torch.Generator().manual_seed(seed)
    c, b, w, f, h = (torch.randn(n, d, generator=gen, dtype=F64) for _ in range(5))
    w = 0.3 * w
    e = c + 0.5 * torch.randn(n, d, generator=gen, dtype=F64)
    params = (c, b, w, e, f, h)

    def phi(u, *prm):
        return _synthetic_features(u, *prm)[:p]

    jac, hes = vmap(jacrev(phi)), vmap(hessian(phi))

    def derivatives(index, actions):
        prm = [q[index] for q in params]
        return jac(actions, *prm), hes(actions, *prm)

    def reward(u, *prm):
        return theta @ phi(u, *prm)

    reward_grad, reward_hess = vmap(jacrev(reward)), vmap(hessian(reward))
    u = c.clone()
    for _ in range(30):  # Newton to the optimum of theta . phi
        g = reward_grad(u, *params)
        if float(g.abs().max()) < 1e-10:
            break
        u = u + torch.linalg.solve(-reward_hess(u, *params), g)
    assert float(g.abs().max()) < 1e-10, "Newton did not reach the optimum"
    return sample_laplace_demonstrations(u, theta, derivatives, gen)


@pytest.mark.parametrize("p, n", [(5, 50), (7, 100)])
def test_known_answer_on_a_non_quadratic_reward(p, n):
    # theta* about 100x the unit scale: tight demonstrations, near-quadratic reward over their
    # spread, so the Laplace bias is below the sampling noise (at 10x the quartic feature's
    # weight is biased by ~10 standard errors).
    theta_star = 100.0 * torch.tensor([1.0, 2.0, 0.5, 1.0, 0.5, 1.0, 2.0][:p], dtype=F64)
    sample = _synthetic_demonstrations(p, n, d=60, theta=theta_star, seed=20 + p)
    res = fit_irl(sample.G, sample.Hs)
    assert res.converged, res.message
    theta = torch.tensor(res.theta, dtype=F64)
    cosine = float(theta @ theta_star / (theta.norm() * theta_star.norm()))
    assert cosine >= 0.99
    assert float(theta.norm() / theta_star.norm()) == pytest.approx(1.0, abs=0.1)
    z = (theta - theta_star) / torch.tensor(res.standard_errors, dtype=F64)
    assert float(z.abs().max()) < 4.0, z  # the standard errors describe the actual error


def _scenario_known_answer(p: int, n: int, seed: int, multiple: float):
    """theta* = ``multiple`` x the best scale of a fixed direction on hand-made lane changes;
    u* from the planner; Laplace samples around u*; the fit. Returns (theta*, sample, result)."""
    k = 70
    scene = lane_change_batch(n=n, k=k, seed=seed)
    # c_p = c_f = 300 instead of the default 50: with z in 0.05-1.55 m and the default, the
    # gradient columns of phi_pz / phi_fz are within cosine 0.9998 of phi_p / phi_f, so their
    # weights are not identifiable from 100 demonstrations (the fit flags it; the known
    # answer cannot be checked). Here they are at cosine ~0.99.
    config = FeatureConfig(c_p=300.0, c_f=300.0)
    features = FEATURE_NAMES[:p]
    human = scene.ego_actions
    normaliser = FeatureNormaliser.fit(
        compute_features(rollout(scene.ego_states[:, 0], human), human, scene, config)
    )

    def derivatives(index, actions):
        actions = actions.reshape(len(index), k, 2)
        return feature_derivatives(scene.select(index), actions, config, normaliser, features)

    direction = torch.tensor([0.5, 1.0, 1.0, 0.5, 1.0, 0.5, 1.0][:p], dtype=F64)
    typical = best_scale(direction.numpy(), *derivatives(torch.arange(n), human.reshape(n, -1)))
    theta_star = multiple * typical * direction
    reward = LinearReward(theta_star, features, config, normaliser)
    planned = plan(scene, reward, PlannerConfig(grad_tol=1e-9))
    assert bool(planned.converged.all())
    gen = torch.Generator().manual_seed(seed)
    sample = sample_laplace_demonstrations(
        planned.actions.reshape(n, -1), theta_star, derivatives, gen
    )
    return theta_star, sample, fit_irl(sample.G, sample.Hs, feature_names=features)


@pytest.mark.parametrize(
    "p, n, seed",
    [
        (5, 50, 0),
        # 7 features need N = 200 here: at N = 100 the cosine is 0.96-0.999 over seeds, the
        # error sitting along the phi_f / phi_fz direction within 2.6 standard errors, i.e.
        # sampling noise of two near-collinear weights, not bias.
        (7, 200, 1),
    ],
)
def test_known_answer_on_lane_change_features(p, n, seed):
    # theta* about 10x the scale the human demonstrations would give this direction: tight
    # demonstrations (the prototype's regime; at 1x the Laplace bias breaks recovery).
    theta_star, sample, res = _scenario_known_answer(p, n, seed, multiple=10.0)
    assert bool(sample.negative_definite.all())
    assert res.converged, res.message
    assert res.n_used == n and res.theta_r == 0.0
    theta = torch.tensor(res.theta, dtype=F64)
    cosine = float(theta @ theta_star / (theta.norm() * theta_star.norm()))
    assert cosine >= 0.99, (cosine, res.theta, theta_star, sample.redrawn)
    assert float(theta.norm() / theta_star.norm()) == pytest.approx(1.0, abs=0.1)


def test_an_extrapolated_step_keeps_theta_r_above_the_rounds_floor():
    # L_n = log(theta + theta_r) + const here (G = 0, H = -I): with a large multiplier the
    # penalised objective keeps rising as theta_r falls, so the line search extrapolates; the
    # projection of a doubled step must keep theta_r at its floor, not put it at 0 (where the
    # next round would start on the edge of the positive-definite set).
    G = torch.zeros(3, 1, 2, dtype=torch.float64)
    Hs = -torch.eye(2, dtype=torch.float64).expand(3, 1, 2, 2).clone()
    x = np.array([1.0, 0.5])
    step = np.array([0.0, -(1.0 - 0.03) * 0.5])
    penalty = Penalty(lam=10.0, mu=0.0)
    start = laplace_point(x[:1], G, Hs, float(x[1]))
    value = start.total - 3 * penalty.lam * x[1]
    gain = 3 * (10.0 - 1.0 / 1.5) * 0.97 * 0.5  # -dobjective/dtheta_r times the step
    trial = _line_search(G, Hs, x, step, (value, gain, 1e-12), 2, penalty, 0.03 * 0.5)
    assert trial.theta_r == pytest.approx(0.015)
    unfloored = _line_search(G, Hs, x, step, (value, gain, 1e-12), 2, penalty)
    assert unfloored.theta_r == 0.0  # what the floor prevents
