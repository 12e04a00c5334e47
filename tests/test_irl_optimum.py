"""The Laplace likelihood at the planner's optimum: third derivatives, the likelihood's
gradient and Fisher information against finite differences and Monte Carlo, the fit's known
answer."""

from __future__ import annotations

import math

import pytest
import torch
from scenario_factory import lane_change_batch
from torch.func import hessian, jacrev, jvp, vmap

from unpred.experiments.well_specified import with_ego_actions
from unpred.irl import fit_irl
from unpred.irl.optimum import (
    OptimumConfig,
    OptimumObjective,
    Sensitivity,
    fit_optimum,
    optimum_log_likelihood,
    optimum_value_and_grad,
    sensitivities,
)
from unpred.irl.optimum.fit import (
    ascent_step,
    fisher_step_size,
    nearer_branches,
    secant_correction,
)
from unpred.irl.sampling import sample_laplace_demonstrations
from unpred.planning.planner import PlannerConfig
from unpred.reward.derivatives import feature_derivatives, local_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    FEATURE_NAMES,
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
    feature_indices,
    features_at,
    step_context,
)
from unpred.reward.hessian_derivative import (
    assemble,
    hessian_contraction_gradient,
    hessian_directional_derivatives,
    local_reward_derivatives,
)
from unpred.utils.errors import ConfigError

F64 = torch.float64
THETA = (1.0, 2.0, 5.0, 1.5, 1.0, 1.0, 0.5)


def normaliser_for(scene, config):
    actions = scene.ego_actions
    states = rollout(scene.ego_states[:, 0], actions)
    return FeatureNormaliser.fit(compute_features(states, actions, scene, config))


def relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


# ------------------------------------------------------------------ third derivatives of R


def test_out_of_place_assembly_equals_feature_derivatives():
    scene = lane_change_batch(n=3, k=10, seed=1)
    config = FeatureConfig()
    norm = normaliser_for(scene, config)
    G, Hs = feature_derivatives(scene, scene.ego_actions, config, norm, FEATURE_NAMES)
    idx = feature_indices(FEATURE_NAMES)
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    ctx = step_context(scene)
    lg, lh = local_derivatives(states, scene.ego_actions, ctx, config, idx, norm.scale[idx])
    g, h = assemble(scene.ego_states[:, 0], states, lg, lh)
    torch.testing.assert_close(g, G, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(h, Hs, rtol=1e-12, atol=1e-12)
    # The theta-weighted local derivatives of the third-derivative path agree with them.
    theta = torch.tensor(THETA, dtype=F64)
    weight = norm.scale[idx] * theta
    l1, l2, l3 = local_reward_derivatives(states, scene.ego_actions, ctx, config, idx, weight)
    torch.testing.assert_close(l1, (lg * theta[:, None]).sum(2), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(l2, (lh * theta[:, None, None]).sum(2), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(l3, l3.transpose(-1, -3), rtol=0, atol=0)  # symmetric


def test_hessian_derivative_matches_forward_mode_through_the_reference_hessian():
    k, n = 8, 2
    scene = lane_change_batch(n=n, k=k, seed=2)
    config = FeatureConfig()
    norm = normaliser_for(scene, config)
    theta = torch.tensor(THETA, dtype=F64)
    idx = feature_indices(FEATURE_NAMES)
    x0, ctx = scene.ego_states[:, 0], step_context(scene)
    directions = torch.randn(n, 3, 2 * k, generator=torch.Generator().manual_seed(0), dtype=F64)
    T = hessian_directional_derivatives(
        scene, scene.ego_actions, directions, theta, config, norm, FEATURE_NAMES, chunk_size=1
    )

    def reward(u, x0_i, ctx_i):
        steps = u.reshape(k, 2)
        raw = features_at(rollout(x0_i, steps), steps, ctx_i, config)
        return raw[:, idx].sum(0) * norm.scale[idx] @ theta

    def along(i: int, d: torch.Tensor) -> torch.Tensor:
        ctx_i = type(ctx)(*(t[i] for t in ctx))
        u = scene.ego_actions[i].reshape(-1)
        return jvp(lambda v: hessian(reward)(v, x0[i], ctx_i), (u,), (d,))[1]

    for i in range(n):
        ref = torch.stack([along(i, d) for d in directions[i]])
        assert relative_error(T[i], ref) < 1e-12


def test_contraction_gradient_is_the_hessian_derivative_contracted(monkeypatch):
    # <W, T[v]> = c . v for every direction v, c = grad_u <W, H_R(u)>: one reverse pass.
    # Blocks of 2 scenarios (LOCAL_BLOCK) and chunks of 1, so that the slicing is exercised.
    monkeypatch.setattr("unpred.reward.hessian_derivative.LOCAL_BLOCK", 2)
    k, n = 9, 3
    scene = lane_change_batch(n=n, k=k, seed=5)
    config = FeatureConfig()
    norm = normaliser_for(scene, config)
    theta = torch.tensor(THETA, dtype=F64)
    gen = torch.Generator().manual_seed(4)
    W = torch.randn(n, 2 * k, 2 * k, generator=gen, dtype=F64)
    W = W + W.mT
    directions = torch.randn(n, 4, 2 * k, generator=gen, dtype=F64)
    T = hessian_directional_derivatives(
        scene, scene.ego_actions, directions, theta, config, norm, FEATURE_NAMES
    )
    c = hessian_contraction_gradient(
        scene, scene.ego_actions, W, theta, config, norm, FEATURE_NAMES, chunk_size=1
    )
    expected = torch.einsum("nij,nmij->nm", W, T)
    assert relative_error(torch.einsum("nd,nmd->nm", c, directions), expected) < 1e-12
    # And c itself against reverse mode through the whole composition (rollout, the local
    # derivatives by nested forward mode, the assembly) of <W, H_R(u)>.
    idx = feature_indices(FEATURE_NAMES)
    x0, ctx = scene.ego_states[:, 0], step_context(scene)
    weight = norm.scale[idx] * theta

    def contraction(u):
        states = rollout(x0, u)
        lg, lh = local_derivatives(states, u, ctx, config, idx, weight)
        h = assemble(x0, states, lg.sum(2, keepdim=True), lh.sum(2, keepdim=True))[1][:, 0]
        return (W * h).sum()

    reference = torch.func.grad(contraction)(scene.ego_actions).reshape(n, 2 * k)
    assert relative_error(c, reference) < 1e-10


# -------------------------------------------------- the likelihood's algebra on small problems


def test_quadratic_reward_gives_the_exact_gaussian_and_its_autograd_gradient():
    # F_j = -1/2 (u - c_j)^T P_j (u - c_j): u*(theta) = (sum theta_j P_j)^-1 sum theta_j P_j c_j
    # in closed form, H constant (T = 0), and L_n = log N(u_n; u*, A^-1) exactly.
    gen = torch.Generator().manual_seed(3)
    d, p, n = 5, 3, 4
    X = torch.randn(p, d, d, generator=gen, dtype=F64)
    P = X @ X.mT + 0.3 * torch.eye(d, dtype=F64)
    c = torch.randn(n, p, d, generator=gen, dtype=F64)
    u_n = torch.randn(n, d, generator=gen, dtype=F64)
    theta = torch.tensor([0.7, 1.3, 0.4], dtype=F64)

    def optimum(t):
        A = torch.einsum("p,pij->ij", t, P)
        return torch.linalg.solve(A, torch.einsum("p,pij,npj->ni", t, P, c).T).T, A

    def exact(t):
        u_star, A = optimum(t)
        return torch.distributions.MultivariateNormal(u_star, precision_matrix=A).log_prob(u_n)

    u_star, _ = optimum(theta)
    G = -torch.einsum("pij,npj->npi", P, u_star[:, None] - c)
    Hs = -P.expand(n, p, d, d)
    ev = optimum_value_and_grad(theta, u_n - u_star, G, Hs, torch.zeros_like(Hs))
    torch.testing.assert_close(ev.value, exact(theta), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(optimum_log_likelihood(theta, u_n - u_star, Hs), ev.value)
    auto = torch.func.jacrev(exact)(theta)
    torch.testing.assert_close(ev.grad, auto, rtol=1e-10, atol=1e-12)


def _curved_problem(n: int = 5, d: int = 6, seed: int = 4):
    """Concave, non-quadratic features of u (d,) per scenario, their u*(theta) by Newton, and
    the likelihood's inputs at u*: a problem with third derivatives but no planner."""
    gen = torch.Generator().manual_seed(seed)
    c, b = (torch.randn(n, d, generator=gen, dtype=F64) for _ in range(2))
    w = 0.5 * torch.randn(n, d, generator=gen, dtype=F64)

    def phi(u, c, b, w):
        return torch.stack(
            [
                -((u - c) ** 2).sum() / d,
                -torch.log(torch.cosh(u - b)).sum() / d,
                -torch.exp(w @ u / math.sqrt(d)),
            ]
        )

    jac, hes = vmap(jacrev(phi)), vmap(hessian(phi))

    def optimum(theta):
        u = c.clone()
        for _ in range(60):
            g = torch.einsum("p,npd->nd", theta, jac(u, c, b, w))
            H = torch.einsum("p,npij->nij", theta, hes(u, c, b, w))
            u = u - torch.linalg.solve(H, g)
        return u

    def third(theta, u, s):
        def reward_hessian(v, ci, bi, wi):
            return hessian(lambda z: theta @ phi(z, ci, bi, wi))(v)

        def one(ui, si, ci, bi, wi):
            return vmap(lambda t: jvp(lambda v: reward_hessian(v, ci, bi, wi), (ui,), (t,))[1])(si)

        return vmap(one)(u, s, c, b, w)

    def inputs(theta):
        u = optimum(theta)
        G, Hs = jac(u, c, b, w), hes(u, c, b, w)
        sens = sensitivities(theta, G, Hs)
        return u, G, Hs, sens, third(theta, u, sens.s)

    return inputs


def test_gradient_and_sensitivity_match_finite_differences_through_the_optimum():
    inputs = _curved_problem()
    theta = torch.tensor([0.8, 1.5, 0.6], dtype=F64)
    u, G, Hs, sens, T = inputs(theta)
    u_n = u + 0.7 * torch.randn(u.shape, generator=torch.Generator().manual_seed(5), dtype=F64)
    ev = optimum_value_and_grad(theta, u_n - u, G, Hs, T, sens)
    h = 1e-5
    for j in range(3):
        step = torch.zeros(3, dtype=F64)
        step[j] = h
        plus, minus = inputs(theta + step), inputs(theta - step)
        fd_s = (plus[0] - minus[0]) / (2 * h)
        assert relative_error(sens.s[:, j], fd_s) < 1e-7
        fd = (
            optimum_log_likelihood(theta + step, u_n - plus[0], plus[2])
            - optimum_log_likelihood(theta - step, u_n - minus[0], minus[2])
        ) / (2 * h)
        assert relative_error(ev.grad[:, j], fd) < 1e-7
    # Without the third-derivative term the gradient is wrong: the check can fail.
    wrong = optimum_value_and_grad(theta, u_n - u, G, Hs, torch.zeros_like(T), sens)
    assert relative_error(wrong.grad, ev.grad) > 1e-3


def test_fisher_information_is_the_covariance_of_the_score():
    inputs = _curved_problem(n=1, seed=6)
    theta = torch.tensor([0.5, 2.0, 1.0], dtype=F64)
    _, G, Hs, sens, T = inputs(theta)
    m, d = 40000, G.shape[-1]
    xi = torch.randn(m, d, 1, generator=torch.Generator().manual_seed(7), dtype=F64)
    e = torch.linalg.solve_triangular(sens.chol[0].mT, xi, upper=True).squeeze(-1)  # ~ N(0, A^-1)
    many = Sensitivity(sens.chol.expand(m, d, d), sens.ok.expand(m), sens.s.expand(m, -1, -1))
    ev = optimum_value_and_grad(
        theta, e, G.expand(m, -1, -1), Hs.expand(m, -1, -1, -1), T.expand(m, -1, -1, -1), many
    )
    fisher = ev.fisher[0]
    scale = fisher.diagonal().sqrt()
    cov = torch.cov(ev.grad.T)
    assert float(((cov - fisher) / torch.outer(scale, scale)).abs().max()) < 0.03
    z = ev.grad.mean(0) / (ev.grad.std(0) / math.sqrt(m))
    assert float(z.abs().max()) < 4.0
    assert float(torch.linalg.eigvalsh(fisher).min()) > 0


def test_best_scale_is_the_closed_form_rescaling_of_the_likelihood():
    inputs = _curved_problem(n=3, seed=8)
    theta = torch.tensor([0.9, 0.4, 1.2], dtype=F64)
    u, G, Hs, sens, T = inputs(theta)
    e = torch.randn(u.shape, generator=torch.Generator().manual_seed(9), dtype=F64)
    base = optimum_log_likelihood(theta, e, Hs)
    # u* does not depend on the scale of theta: L(c theta) at the same u* and Hs.
    for c in (0.5, 3.0):
        torch.testing.assert_close(inputs(c * theta)[0], u, rtol=1e-10, atol=1e-12)
        q = optimum_value_and_grad(theta, e, G, Hs, T, sens, fisher=False).q
        expected = base - 0.5 * (c - 1.0) * q + 0.5 * e.shape[1] * math.log(c)
        torch.testing.assert_close(optimum_log_likelihood(c * theta, e, Hs), expected)


# ------------------------------------------------------------- through the real planner


@pytest.fixture(scope="module")
def world():
    """Five short lane changes, the 7-feature reward at theta* and draws around its plans."""
    k = 12
    scene = lane_change_batch(n=5, k=k, seed=0)
    config = FeatureConfig()
    norm = normaliser_for(scene, config)
    theta = 3.0 * torch.tensor(THETA, dtype=F64)
    objective = OptimumObjective(
        scene, FEATURE_NAMES, config, norm, OptimumConfig(plan_grad_tol=1e-13), PlannerConfig()
    )
    at_star = objective.at(theta)
    assert bool(at_star.used.all())

    def derivatives(index, actions):
        sub = scene.select(index)
        return feature_derivatives(sub, actions.view(-1, k, 2), config, norm, FEATURE_NAMES)

    gen = torch.Generator().manual_seed(1)
    draws = sample_laplace_demonstrations(
        at_star.actions.reshape(5, -1), theta, derivatives, gen, max_rounds=0
    )
    drawn = with_ego_actions(scene, draws.actions.view(5, k, 2))
    return drawn, config, norm, theta, at_star.actions


def test_gradient_matches_finite_differences_through_replanning(world):
    drawn, config, norm, theta, plans = world
    objective = OptimumObjective(
        drawn, FEATURE_NAMES, config, norm, OptimumConfig(plan_grad_tol=1e-13), PlannerConfig()
    )
    point = objective.differentiate(objective.at(theta, init=plans))
    assert bool(point.used.all())
    fd = torch.zeros_like(point.grad)
    fd_plans = torch.zeros_like(point.sensitivity)
    for j in range(len(theta)):
        h = 1e-5 * float(theta[j])
        step = torch.zeros_like(theta)
        step[j] = h
        plus = objective.at(theta + step, init=point.actions)
        minus = objective.at(theta - step, init=point.actions)
        fd[:, j] = (plus.value - minus.value) / (2 * h)
        fd_plans[:, j] = (plus.actions - minus.actions).reshape(5, -1) / (2 * h)
    assert relative_error(point.grad, fd) < 1e-6
    assert relative_error(point.sensitivity, fd_plans) < 1e-5
    # The scores alone (one reverse pass for the third derivatives) are the same scores.
    scores = objective.differentiate(objective.at(theta, init=plans), fisher=False)
    assert scores.fisher is None
    assert relative_error(scores.grad, point.grad) < 1e-10
    assert relative_error(scores.grad, fd) < 1e-6


def test_score_at_the_truth_has_mean_zero_and_a_wrong_score_does_not():
    # 80 draws from N(u*(theta*), A*^-1); the score of the true density has mean 0.
    k, n = 10, 80
    scene = lane_change_batch(n=n, k=k, seed=4)
    config = FeatureConfig()
    norm = normaliser_for(scene, config)
    features = FEATURE_NAMES[:5]
    theta = 3.0 * torch.tensor(THETA[:5], dtype=F64)
    objective = OptimumObjective(scene, features, config, norm, OptimumConfig(), PlannerConfig())
    at_star = objective.at(theta)
    keep = torch.nonzero(at_star.used).flatten()
    scene = scene.select(keep)

    def derivatives(index, actions):
        sub = scene.select(index)
        return feature_derivatives(sub, actions.view(-1, k, 2), config, norm, features)

    u_star = at_star.actions[keep]
    gen = torch.Generator().manual_seed(2)
    draws = sample_laplace_demonstrations(
        u_star.reshape(len(keep), -1), theta, derivatives, gen, max_rounds=0
    )
    drawn = with_ego_actions(scene, draws.actions.view(-1, k, 2))
    at_draws = OptimumObjective(drawn, features, config, norm, OptimumConfig(), PlannerConfig())
    point = at_draws.differentiate(at_draws.evaluate(theta, u_star, torch.ones(len(keep)) > 0))
    score = point.grad[point.used]

    def z(values):
        return values.mean(0) / (values.std(0) / math.sqrt(len(values)))

    assert len(score) >= 70
    assert float(z(score).abs().max()) < 3.0
    # The same draws with the log-determinant's derivative left out of the score.
    G, Hs = feature_derivatives(drawn, u_star, config, norm, features)
    e = (drawn.ego_actions - u_star).reshape(len(keep), -1)
    sens = sensitivities(theta, G, Hs)
    T = torch.zeros_like(Hs)  # zero keeps -H_k as dA_k: the omission below is the only change
    ev = optimum_value_and_grad(theta, e, G, Hs, T, sens, fisher=False)
    trace = 0.5 * torch.einsum("nij,npij->np", torch.cholesky_inverse(sens.chol), -Hs)
    assert float(z((ev.grad - trace)[point.used]).abs().max()) > 10.0


KNOWN_FEATURES = ("phi_d", "phi_v", "phi_a", "phi_p")
"""phi_f is left out of the known answer: its gradient columns are within cosine 0.99 of
phi_d's on these lane changes, so 40 of them cannot split the two weights."""


@pytest.fixture(scope="module")
def known_answer():
    """40 lane changes drawn from the Laplace model at the optimum of a known theta*, the
    paper's fit on them and the fit at the optimum from it."""
    k, n = 12, 40
    scene = lane_change_batch(n=n, k=k, seed=3)
    config = FeatureConfig()
    norm = normaliser_for(scene, config)
    features = KNOWN_FEATURES
    theta = 3.0 * torch.tensor(THETA[:4], dtype=F64)
    objective = OptimumObjective(scene, features, config, norm, OptimumConfig(), PlannerConfig())
    at_star = objective.at(theta)
    assert bool(at_star.used.all())

    def derivatives(index, actions):
        sub = scene.select(index)
        return feature_derivatives(sub, actions.view(-1, k, 2), config, norm, features)

    gen = torch.Generator().manual_seed(3)
    draws = sample_laplace_demonstrations(
        at_star.actions.reshape(n, -1), theta, derivatives, gen, max_rounds=0
    )
    drawn = with_ego_actions(scene, draws.actions.view(n, k, 2))
    ok = draws.negative_definite
    paper = fit_irl(draws.G[ok], draws.Hs[ok], feature_names=features)
    # One start here (the second is tested on its own below): the paper's estimate.
    result = fit_optimum(
        drawn, features, config, norm, paper.theta, OptimumConfig(extra_start="none")
    )
    return theta, paper, result


def test_fit_recovers_theta_star_within_its_standard_errors(known_answer):
    theta, _, result = known_answer
    assert result.converged, result.message
    assert result.method == "optimum" and result.n_used == result.n_total == 40
    assert result.n_saddle == 0 and result.n_not_converged == 0
    se = torch.tensor(result.standard_errors, dtype=F64)
    z = (torch.tensor(result.theta, dtype=F64) - theta) / se
    assert float(z.abs().max()) < 3.0, z
    assert [s["start"] for s in result.starts] == ["given"] and result.starts[0]["kept"]
    assert set(result.timing) == {"planning", "derivatives", "likelihood", "total"}
    assert result.to_dict()["method"] == "optimum"


def test_fit_is_a_stationary_point_of_its_likelihood(known_answer):
    _, _, result = known_answer
    # The Fisher step from the result is below step_tol standard errors in every weight.
    theta = torch.tensor(result.theta, dtype=F64)
    score = torch.tensor(result.score, dtype=F64)
    info = torch.tensor(result.fisher, dtype=F64)
    assert fisher_step_size(theta, score, info) == pytest.approx(result.step_se)
    assert result.step_se < OptimumConfig().step_tol
    # Every weight is free, so the expected gain of one more step, score^T I^-1 score / 2,
    # is negligible next to the sampling noise of the log-likelihood (order p / 2).
    assert all(t > 0 for t in result.theta)
    assert float(score @ torch.linalg.solve(info, score)) < 1e-4


def test_bhhh_curvature_reaches_the_same_estimate_with_the_exact_fisher_at_the_end(
    known_answer,
):
    theta_star, paper, result = known_answer
    k, n = 12, 40
    scene = lane_change_batch(n=n, k=k, seed=3)
    config = FeatureConfig()
    norm = normaliser_for(scene, config)
    features = KNOWN_FEATURES
    objective = OptimumObjective(scene, features, config, norm, OptimumConfig(), PlannerConfig())
    at_star = objective.at(theta_star)

    def derivatives(index, actions):
        sub = scene.select(index)
        return feature_derivatives(sub, actions.view(-1, k, 2), config, norm, features)

    draws = sample_laplace_demonstrations(
        at_star.actions.reshape(n, -1),
        theta_star,
        derivatives,
        torch.Generator().manual_seed(3),
        max_rounds=0,
    )
    drawn = with_ego_actions(scene, draws.actions.view(n, k, 2))
    settings = OptimumConfig(extra_start="none", curvature="bhhh_secant")
    bhhh = fit_optimum(drawn, features, config, norm, paper.theta, settings)
    assert bhhh.converged, bhhh.message
    se = torch.tensor(result.standard_errors, dtype=F64)
    shift = (torch.tensor(bhhh.theta, dtype=F64) - torch.tensor(result.theta, dtype=F64)) / se
    assert float(shift.abs().max()) < 0.02, shift
    # The standard errors come from the exact Fisher information, computed at the estimate.
    torch.testing.assert_close(
        torch.tensor(bhhh.standard_errors, dtype=F64), se, rtol=0.02, atol=0.0
    )


def test_kept_derivatives_give_the_same_fit_with_fewer_passes(world, monkeypatch):
    drawn, config, norm, theta, _ = world
    calls = []
    original = OptimumObjective._derivatives

    def counted(self, rows, actions):
        calls.append(rows)
        return original(self, rows, actions)

    monkeypatch.setattr(OptimumObjective, "_derivatives", counted)
    results, passes = {}, {}
    for keep in (True, False):
        calls.clear()
        settings = OptimumConfig(max_iter=3, extra_start="none", keep_derivatives=keep)
        results[keep] = fit_optimum(drawn, FEATURE_NAMES, config, norm, theta, settings)
        passes[keep] = len(calls)
    # The same numbers up to the rounding of BLAS on differently aligned copies.
    for key, rtol in (("theta", 1e-10), ("score", 1e-6), ("fisher", 1e-8)):
        kept, again = (torch.tensor(getattr(results[k], key), dtype=F64) for k in (True, False))
        assert relative_error(kept, again) < rtol, key
    assert results[True].log_likelihood == pytest.approx(results[False].log_likelihood, rel=1e-12)
    assert passes[True] < passes[False]


def test_both_starts_are_reported_and_the_better_one_kept(world):
    drawn, config, norm, theta, _ = world
    settings = OptimumConfig(max_iter=2)
    result = fit_optimum(drawn, FEATURE_NAMES, config, norm, theta, settings)
    assert [s["start"] for s in result.starts] == ["given", "uniform"]
    assert [s["theta_start"] for s in result.starts] == [theta.tolist(), [1.0] * 7]
    (kept,) = [s for s in result.starts if s["kept"]]
    other = [s for s in result.starts if not s["kept"]][0]
    assert kept["log_likelihood"] >= other["log_likelihood"]  # both use all 5 scenarios here
    assert result.theta == kept["theta"] and result.log_likelihood == kept["log_likelihood"]
    assert {h["start"] for h in result.history} == {"given", "uniform"}
    assert all(math.isfinite(s["log_likelihood_cold"]) for s in result.starts)


def test_nearer_branches_only_swap_plans_that_raise_the_likelihood(world):
    drawn, config, norm, theta, _ = world
    objective = OptimumObjective(
        drawn, FEATURE_NAMES, config, norm, OptimumConfig(), PlannerConfig()
    )
    # At a theta far from theta* the planner's plans and the demonstrations' branches differ.
    point = objective.at(theta * torch.linspace(0.2, 3.0, 7, dtype=F64))
    merged, swapped = nearer_branches(objective, point)
    assert swapped > 0
    keep = merged.used & point.used
    assert bool((merged.value[keep] >= point.value[keep]).all())
    changed = (merged.actions - point.actions).abs().amax((1, 2)) > 0
    assert int(changed.sum()) == swapped
    assert bool((merged.value[changed] > point.value[changed]).all())


# ------------------------------------------------------------------ solver pieces, config


def test_secant_correction_satisfies_the_secant_condition():
    gen = torch.Generator().manual_seed(10)
    X = torch.randn(4, 4, generator=gen, dtype=F64)
    info = X @ X.T + torch.eye(4, dtype=F64)
    J = info + 0.5 * torch.diag(torch.tensor([1.0, 2.0, 0.0, 0.5], dtype=F64))
    s = torch.randn(4, generator=gen, dtype=F64)
    S = secant_correction(torch.zeros(4, 4, dtype=F64), s, J @ s, info)
    torch.testing.assert_close((info + S) @ s, J @ s)
    torch.testing.assert_close(S, S.T)
    # A pair without concave curvature leaves the correction alone.
    assert torch.equal(secant_correction(S, s, -J @ s, info), S)


def test_ascent_step_holds_weights_at_zero_that_want_to_fall():
    info = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=F64)
    theta = torch.tensor([1.0, 0.0], dtype=F64)
    step, se, free = ascent_step(theta, torch.tensor([1.0, -1.0], dtype=F64), info)
    assert free.tolist() == [True, False] and float(step[1]) == 0.0
    assert float(step[0]) == pytest.approx(0.5) and float(se[0]) == pytest.approx(math.sqrt(0.5))
    assert math.isnan(float(se[1]))
    step, _, free = ascent_step(theta, torch.tensor([1.0, 1.0], dtype=F64), info)
    torch.testing.assert_close(step, torch.linalg.solve(info, torch.ones(2, dtype=F64)))


def test_unconverged_plans_are_excluded_and_counted(world):
    drawn, config, norm, theta, plans = world
    # a tolerance no plan can meet in one Newton step from the human actions
    tight = OptimumConfig(plan_grad_tol=1e-300, newton_iter=1)
    objective = OptimumObjective(drawn, FEATURE_NAMES, config, norm, tight, PlannerConfig())
    point = objective.at(theta, init=drawn.ego_actions)
    assert int(point.used.sum()) == 0 and bool(torch.isinf(point.value).all())
    assert point.log_likelihood() == 0.0


@pytest.mark.parametrize(
    "key, value",
    [
        ("max_iter", 0),
        ("step_tol", 0.0),
        ("plan_grad_tol", -1.0),
        ("switch_distance", 0.0),
        ("extra_start", "random"),
        ("curvature", "hessian"),
        ("block_size", 0),
        ("step_growth", 0.5),
        ("sufficient_increase", 0.5),
    ],
)
def test_bad_settings_are_refused_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=f"irl.optimum.{key}"):
        OptimumConfig(**{key: value})


def test_a_bad_start_is_refused(world):
    drawn, config, norm, _, _ = world
    with pytest.raises(ConfigError, match="theta_init"):
        fit_optimum(drawn, FEATURE_NAMES, config, norm, [0.0] * 7)
    with pytest.raises(ConfigError, match="theta_init"):
        fit_optimum(drawn, FEATURE_NAMES, config, norm, [1.0] * 5)
