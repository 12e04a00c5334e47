"""The planner on hand-built lane changes with the real 7-feature reward."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.optimize
import torch
from scenario_factory import demonstrated_reward, lane_change_batch

from unpred.planning.optimisers import Status, autograd_hessian
from unpred.planning.planner import PlannerConfig, ScenarioObjective, plan, start_actions
from unpred.reward.dynamics import rollout
from unpred.reward.features import FeatureNormaliser
from unpred.utils.errors import ConfigError

K = 30
THETA = (1.0, 2.0, 5.0, 1.5, 1.0, 1.0, 0.5)


@pytest.fixture(scope="module")
def scene():
    mask = torch.ones(4, 4, K + 1, dtype=torch.bool)
    mask[1, 3] = False  # no target-lane follower
    mask[2, 0, 15:] = False  # the preceding car leaves half-way
    return lane_change_batch(n=4, k=K, seed=3, mask=mask)


@pytest.fixture(scope="module")
def reward(scene):
    return demonstrated_reward(scene, THETA)


@pytest.fixture(scope="module")
def planned(scene, reward):
    return plan(scene, reward, PlannerConfig())


def reward_and_grad(reward, actions, scene):
    u = actions.clone().requires_grad_(True)
    value = reward.total(u, scene)
    (grad,) = torch.autograd.grad(value.sum(), u)
    return value.detach(), grad


def test_objective_equals_reward_total(scene, reward):
    objective = ScenarioObjective(scene, reward)
    rows = torch.tensor([6, 1, 3])  # row 6 is scenario 2 of a second stacked start
    u = scene.ego_actions[rows % 4].reshape(3, -1) + 0.1
    u.requires_grad_(True)
    ours = objective(u, rows)
    (g_ours,) = torch.autograd.grad(ours.sum(), u)
    value, grad = reward_and_grad(reward, u.detach().view(3, K, 2), scene.select(rows % 4))
    assert torch.allclose(ours, value, rtol=1e-13)
    assert torch.allclose(g_ours.view(3, K, 2), grad, rtol=1e-12, atol=1e-14)


def test_plans_are_stationary_points_of_the_reward(scene, reward, planned):
    assert planned.converged.all(), planned.status
    value, grad = reward_and_grad(reward, planned.actions, scene)
    assert torch.allclose(planned.reward, value, rtol=1e-12)
    relative = grad.abs().amax(dim=(1, 2)) / value.abs().clamp_min(1.0)
    assert (relative <= 1e-6).all()
    assert torch.allclose(planned.relative_grad, relative, rtol=1e-9)
    # the plan is a better lane change than the human's under the reward it maximises
    human, _ = reward_and_grad(reward, scene.ego_actions, scene)
    assert (planned.reward > human).all()


def test_states_are_the_rollout_of_the_actions(scene, planned):
    assert planned.actions.shape == (4, K, 2) and planned.states.shape == (4, K + 1, 3)
    assert torch.equal(planned.states[:, 0], scene.ego_states[:, 0])
    assert torch.allclose(planned.states[:, 1:], rollout(scene.ego_states[:, 0], planned.actions))


def test_agrees_with_scipy_lbfgsb_per_scenario(scene, reward, planned):
    for i in range(len(scene)):
        sub = scene.select([i])

        def fun(u, sub=sub):
            value, grad = reward_and_grad(reward, torch.from_numpy(u).view(1, K, 2), sub)
            return -float(value), -grad.numpy().ravel()

        u0 = start_actions(sub, "initial_speed").numpy().ravel()
        res = scipy.optimize.minimize(
            fun,
            u0,
            jac=True,
            method="L-BFGS-B",
            options={"maxcor": 10, "gtol": 1e-6 * abs(fun(u0)[0]), "ftol": 0.0, "maxiter": 2000},
        )
        ref = -res.fun
        assert planned.reward[i] >= ref - 1e-9 * abs(ref)
        ref_states = rollout(sub.ego_states[:, 0], torch.from_numpy(res.x).view(1, K, 2))
        gap = (planned.states[i, 1:, :2] - ref_states[0, :, :2]).norm(dim=-1).max()
        assert gap < 0.02, f"scenario {i}: plans {gap:.3g} m apart"


def test_newton_finds_the_same_plans(scene, reward, planned):
    newton = plan(scene, reward, PlannerConfig(method="newton"))
    assert newton.converged.all()
    assert torch.allclose(newton.reward, planned.reward, rtol=1e-9)
    assert (newton.states - planned.states)[..., :2].norm(dim=-1).max() < 0.02
    assert (newton.iterations < planned.iterations).all()


def test_chunks_and_extra_starts(scene, reward, planned):
    chunked = plan(scene, reward, PlannerConfig(chunk_size=3))
    # batches of other sizes round differently (1e-12), which the iterations amplify
    assert torch.allclose(chunked.actions, planned.actions, rtol=1e-8, atol=1e-8)
    assert torch.equal(chunked.iterations, planned.iterations)
    starts = ("initial_speed", "target_lane_speed")
    multi = plan(scene, reward, PlannerConfig(starts=starts))
    other = plan(scene, reward, PlannerConfig(starts=starts[1:]))
    assert multi.converged.all()
    assert torch.allclose(multi.reward, torch.maximum(planned.reward, other.reward), rtol=1e-12)
    kept = torch.where(multi.start == 0, planned.reward, other.reward)
    assert torch.allclose(multi.reward, kept, rtol=1e-12)


def test_start_speeds(scene):
    initial = start_actions(scene, "initial_speed")
    assert torch.equal(initial[..., 0], scene.ego_actions[:, :1, 0].expand(4, K))
    assert (initial[..., 1] == 0).all()
    target = start_actions(scene, "target_lane_speed")[:, 0, 0]
    # lane_change_batch: target preceding 20.5 m/s, target follower 22 m/s (absent in row 1)
    assert torch.allclose(target, torch.tensor([21.25, 20.5, 21.25, 21.25], dtype=torch.float64))


def test_not_converged_is_flagged_or_polished(scene, reward, planned):
    two = scene.select([0, 1])
    short = plan(two, reward, PlannerConfig(max_iter=3, polish_iter=0))
    assert not short.converged.any() and not short.polished.any()
    assert (short.status == Status.MAX_ITER).all() and (short.iterations == 3).all()
    polished = plan(two, reward, PlannerConfig(max_iter=3))
    assert polished.polished.all() and polished.converged.all()
    assert (polished.iterations > 3).all() and (polished.reward > short.reward).all()
    assert torch.allclose(polished.reward, planned.reward[:2], rtol=1e-9)


@pytest.mark.parametrize(
    "bad",
    [
        {"method": "adam"},
        {"starts": ("human",)},
        {"starts": ()},
        {"chunk_size": -1},
        {"line_search": "exact"},
        {"grad_test": "absolute"},
        {"hessian": "finite_differences"},
        {"preconditioner": "diagonal"},
        {"precondition_after": -1},
    ],
)
def test_bad_config_is_rejected(scene, reward, bad):
    with pytest.raises(ConfigError):
        plan(scene.select([0]), reward, PlannerConfig(**bad))


def test_float32_scene_is_planned_in_float64(scene, reward, planned):
    result = plan(scene.select([0]).to(dtype=torch.float32), reward, PlannerConfig())
    assert result.actions.dtype == torch.float64 and result.converged.all()
    assert np.isclose(float(result.reward[0]), float(planned.reward[0]), rtol=1e-5)


def test_config_file_gives_the_defaults():
    from pathlib import Path

    from omegaconf import OmegaConf

    from unpred.utils.options import build

    path = Path(__file__).parents[1] / "conf" / "planner" / "lbfgs.yaml"
    assert build(PlannerConfig, OmegaConf.load(path), "planner") == PlannerConfig()


def test_per_scenario_weights_plan_like_separate_rewards(scene, reward, planned):
    other = replace(reward, theta=torch.tensor((2.0, 1.0, 3.0, 0.5, 2.0, 0.0, 1.0)))
    alone = plan(scene, other, PlannerConfig())
    stacked = type(scene).concat([scene, scene])
    theta = torch.cat([reward.theta.expand(4, 7), other.theta.expand(4, 7)])
    both = plan(stacked, reward, PlannerConfig(chunk_size=3), theta=theta)
    assert torch.allclose(both.actions[:4], planned.actions, rtol=1e-10, atol=1e-10)
    assert torch.allclose(both.actions[4:], alone.actions, rtol=1e-10, atol=1e-10)
    assert torch.allclose(both.reward[4:], alone.reward, rtol=1e-12)
    assert not torch.allclose(alone.actions, planned.actions, atol=1e-3)
    with pytest.raises(ConfigError, match="per-scenario theta"):
        plan(scene, reward, PlannerConfig(), theta=reward.theta.expand(3, 7))


def shifted(reward, shift):
    """``reward`` with every normalised feature raised by ``shift``: R + shift K sum(theta)."""
    norm = reward.normaliser
    span = norm.high - norm.low
    low, high = norm.low - shift * span, norm.high - shift * span
    return replace(reward, normaliser=FeatureNormaliser(low=low, high=high))


def test_a_constant_offset_or_scale_of_the_reward_leaves_the_plans(scene, reward, planned):
    offset = shifted(reward, 100.0)  # adds 36,000 to rewards of about 270
    moved = plan(scene, offset, PlannerConfig())
    assert torch.allclose(
        moved.reward - planned.reward, torch.tensor(36_000.0, dtype=torch.float64)
    )
    assert moved.converged.all()
    assert (moved.states - planned.states)[..., :2].norm(dim=-1).max() < 1e-6
    scaled = plan(scene, replace(reward, theta=50.0 * reward.theta), PlannerConfig())
    assert (scaled.states - planned.states)[..., :2].norm(dim=-1).max() < 1e-6
    # the relative test measures the gradient against |R|, so the offset loosens it 130-fold
    old = PlannerConfig(grad_test="relative")
    before, after = plan(scene, reward, old), plan(scene, offset, old)
    assert after.converged.all() and (after.iterations < before.iterations).any()
    assert (after.states - before.states)[..., :2].norm(dim=-1).max() > 1e-4


def test_a_warm_start_from_the_plan_takes_no_iterations(scene, reward, planned):
    warm = plan(scene, reward, PlannerConfig(chunk_size=3), init=planned.actions)
    assert warm.starts == ("init",) and warm.converged.all()
    assert (warm.iterations == 0).all() and (warm.evaluations == 1).all()
    assert torch.equal(warm.actions, planned.actions)
    assert torch.allclose(warm.reward, planned.reward, rtol=1e-13)
    # from a nearby point it returns to the same plan, faster than from the neutral start
    gen = torch.Generator().manual_seed(0)
    nudge = 1e-3 * torch.randn(planned.actions.shape, generator=gen, dtype=torch.float64)
    near = plan(scene, reward, PlannerConfig(), init=planned.actions + nudge)
    assert near.converged.all() and (near.iterations < planned.iterations).all()
    assert (near.states - planned.states)[..., :2].norm(dim=-1).max() < 1e-5
    with pytest.raises(ConfigError, match="init has shape"):
        plan(scene, reward, PlannerConfig(), init=planned.actions[:, 1:])


def test_assembled_hessian_of_the_objective_matches_autograd(scene, reward):
    theta = torch.stack([reward.theta, 2.0 * reward.theta.flip(0), reward.theta, reward.theta])
    objective = ScenarioObjective(scene, reward, theta)
    rows = torch.tensor([5, 1, 2])  # row 5: scenario 1 of a second stacked start
    u = scene.ego_actions[rows % 4].reshape(3, -1) + 0.05
    ours = objective.hessian(u, rows)
    reference = autograd_hessian(objective, row_indexed=True)(u, rows)
    assert torch.allclose(ours, reference, rtol=1e-9, atol=1e-9 * reference.abs().max())


def test_the_hessian_preconditioner_finds_the_same_plans_sooner(scene, reward, planned):
    plain = plan(scene, reward, PlannerConfig(preconditioner="identity"))
    early = plan(scene, reward, PlannerConfig(precondition_after=5, precondition_every=0))
    assert plain.converged.all() and early.converged.all()
    assert torch.equal(plain.iterations, planned.iterations)  # these converge before 50
    assert (early.iterations < plain.iterations).all()
    assert (early.states - plain.states)[..., :2].norm(dim=-1).max() < 1e-5
    autograd = plan(scene, reward, PlannerConfig(precondition_after=5, hessian="autograd"))
    assert (autograd.states - early.states)[..., :2].norm(dim=-1).max() < 1e-5
