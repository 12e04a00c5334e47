"""Plans continued from the plans under nearby weights (unpred.planning.continuation)."""

from dataclasses import replace

import pytest
import torch
from scenario_factory import demonstrated_reward, lane_change_batch

from unpred.planning.continuation import (
    continued_plans,
    fitted_factors,
    linearised_plans,
    plan_sensitivities,
    shared_metric,
)
from unpred.planning.planner import PlannerConfig, ScenarioObjective, plan
from unpred.utils.errors import ConfigError

K = 30
THETA = (1.0, 2.0, 5.0, 1.5, 1.0, 1.0, 0.5)


@pytest.fixture(scope="module")
def scene():
    return lane_change_batch(n=5, k=K, seed=4)


@pytest.fixture(scope="module")
def reward(scene):
    return demonstrated_reward(scene, THETA)


def nearby_weights(reward, n: int, spread: float, seed: int = 0) -> torch.Tensor:
    """(n, p) weights scaled by independent log-normal factors, as a bootstrap spreads them."""
    gen = torch.Generator().manual_seed(seed)
    noise = torch.randn(n, len(reward.theta), generator=gen, dtype=torch.float64)
    return reward.theta * torch.exp(spread * noise)


def test_continued_plans_reach_the_optimum_under_the_new_weights(scene, reward):
    config = PlannerConfig()
    fitted = plan(scene, reward, config)
    theta = nearby_weights(reward, len(scene), 0.05)
    continued = continued_plans(scene, reward, config, fitted.actions, theta=theta)
    cold = plan(scene, reward, config, theta=theta)
    assert continued.converged.all() and continued.starts == ("init",)
    # the same optimum as the cold plans under those weights (each stays on its branch here)
    gap = (continued.states - cold.states)[..., :2].norm(dim=-1).amax(-1)
    assert gap.max() < 1e-4
    # and not the plan it started from: the weights moved it
    moved = (continued.states - fitted.states)[..., :2].norm(dim=-1).amax(-1)
    assert moved.min() > 1e-3
    # a few steps where the cold plan needs a full L-BFGS run
    assert (continued.iterations < cold.iterations / 2).all()


def test_stacked_scenes_share_the_metric_at_their_start(scene, reward):
    # scenes stacked once per weight vector: the factors of the first N serve all rows
    config = PlannerConfig()
    fitted = plan(scene, reward, config)
    thetas = nearby_weights(reward, 3, 0.05, seed=3)
    stacked = type(scene).concat([scene] * 3)
    weights = thetas.repeat_interleave(len(scene), dim=0)
    init = fitted.actions.repeat(3, 1, 1)
    shared = fitted_factors(scene, reward, fitted.actions)
    together = continued_plans(stacked, reward, config, init, weights, shared)
    assert together.converged.all()
    for b in range(3):
        # alone, each continues with the metric of its own weights: the same optimum
        alone = continued_plans(scene, replace(reward, theta=thetas[b]), config, fitted.actions)
        rows = slice(b * len(scene), (b + 1) * len(scene))
        gap = (together.states[rows] - alone.states)[..., :2].norm(dim=-1).amax(-1)
        assert gap.max() < 1e-5


def test_the_metric_factors_the_rewards_negative_hessian_at_the_start(scene, reward):
    fitted = plan(scene, reward, PlannerConfig())
    factors = fitted_factors(scene, reward, fitted.actions)
    metric = shared_metric(factors)
    stacked = type(scene).concat([scene, scene])
    objective = ScenarioObjective(stacked, reward)
    u = fitted.actions.repeat(2, 1, 1).reshape(2 * len(scene), -1)
    rows = torch.tensor([0, 7, 3])
    chol = metric(u[rows], rows)
    assert torch.allclose(chol @ chol.mT, -objective.hessian(u[rows], rows), rtol=1e-9)


def test_continued_plans_from_the_optimum_take_no_step(scene, reward):
    config = PlannerConfig()
    fitted = plan(scene, reward, config)
    again = continued_plans(scene, reward, config, fitted.actions)
    assert torch.equal(again.actions, fitted.actions)
    assert (again.iterations == 0).all()


def test_a_far_start_still_reaches_a_converged_plan(scene, reward):
    config = PlannerConfig()
    theta = nearby_weights(reward, len(scene), 0.05, seed=1)
    start = plan(scene, reward, config).actions + 0.3
    continued = continued_plans(scene, reward, config, start, theta=theta)
    assert continued.converged.all()
    with pytest.raises(ConfigError, match="metric needs init"):
        plan(scene, reward, config, metric=shared_metric(torch.eye(2 * K)[None]))


def test_sensitivities_are_the_derivative_of_the_optimum_in_theta(scene, reward):
    # du*/dtheta_k against central differences of tightly re-planned optima
    tight = replace(PlannerConfig(), grad_tol=1e-11, polish_iter=50)
    fitted = plan(scene, reward, tight)
    s, ok = plan_sensitivities(scene, reward, fitted.actions)
    assert ok.all() and s.shape == (len(scene), len(reward.theta), 2 * K)
    h = 1e-4
    for k in range(len(reward.theta)):
        step = torch.zeros_like(reward.theta)
        step[k] = h
        up = continued_plans(
            scene, replace(reward, theta=reward.theta + step), tight, fitted.actions
        )
        down = continued_plans(
            scene, replace(reward, theta=reward.theta - step), tight, fitted.actions
        )
        numeric = (up.actions - down.actions).reshape(len(scene), -1) / (2 * h)
        scale = numeric.abs().amax(-1)
        assert ((s[:, k] - numeric).abs().amax(-1) <= 1e-5 * scale + 1e-9).all(), k


def test_linearised_plans_are_exact_to_first_order(scene, reward):
    # the gap to the re-planned optimum shrinks as the square of the change of the weights
    tight = replace(PlannerConfig(), grad_tol=1e-11, polish_iter=50)
    fitted = plan(scene, reward, tight)
    direction = nearby_weights(reward, 1, 1.0, seed=2)[0] - reward.theta
    gaps = []
    for eps in (0.02, 0.01):
        theta = (reward.theta + eps * direction)[None]
        moved, ok = linearised_plans(scene, reward, fitted.actions, theta)
        exact = continued_plans(scene, replace(reward, theta=theta[0]), tight, fitted.actions)
        assert ok.all()
        gaps.append((moved[0] - exact.actions).abs().amax())
        assert (moved[0] - fitted.actions).abs().amax() > 10 * gaps[-1]
    assert 3.0 < gaps[0] / gaps[1] < 5.0
