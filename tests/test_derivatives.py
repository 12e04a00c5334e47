"""Per-feature G and H: central finite differences, known answers, assembly == torch.func."""

import math

import pytest
import torch
from scenario_factory import LANE, lane_change_batch

from unpred.data.scenarios import PRECEDING_SLOTS
from unpred.reward import derivatives
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    FEATURE_NAMES,
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
    step_context,
)
from unpred.reward.linear import LinearReward, summed_features
from unpred.utils.errors import ConfigError

K = 10

SCENES = {
    "lane change": dict(),
    "near neighbours": dict(gaps=(6.0, -5.0, 3.0, -4.0), lateral=(0.4, -0.3, -LANE, -LANE + 0.5)),
    "crosses target centreline": dict(target_line=(-2.8, 0.01)),
    "stops short of the centreline": dict(target_line=(-4.6, 0.01)),
    "partly masked": dict(mask="partial"),
    # Stop-and-go: everyone crawls, so the ego's speed floor is active in phi_p and phi_pz.
    "crawling": dict(
        gaps=(2.0, -1.5, 1.5, -1.0),
        lateral=(0.2, -0.2, -1.0, -1.2),
        speeds=(0.3, 0.25, 0.2, 0.3),
        ego_speed=0.25,
        z_range=(0.02, 0.2),
    ),
}


def make_scene(name: str, n: int = 1, k: int = K, seed: int = 0):
    kwargs = dict(SCENES[name])
    if kwargs.get("mask") == "partial":
        mask = torch.ones(n, 4, k + 1, dtype=torch.bool)
        mask[:, 0, k // 2 :] = False  # preceding car leaves half-way
        mask[:, 3, : k // 3] = False  # follower appears late
        kwargs["mask"] = mask
    return lane_change_batch(n=n, k=k, seed=seed, **kwargs)


def fit_normaliser(scene, config):
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    return FeatureNormaliser.fit(compute_features(states, scene.ego_actions, scene, config))


def random_actions(scene, seed: int, slow: bool = False):
    """The human's actions with noise; ``slow`` for a human below the speed floor."""
    gen = torch.Generator().manual_seed(seed)
    noise = torch.randn(scene.ego_actions.shape, generator=gen, dtype=torch.float64)
    v_noise = 0.05 if slow else 0.5
    return scene.ego_actions + noise * torch.tensor([v_noise, 0.05], dtype=torch.float64)


def kink_margin(scene, actions, config) -> float:
    """Distance of the paper form to its kinks: d = 0, a = 0, |a| = pi/2, |v| = floor."""
    states = rollout(scene.ego_states[:, 0], actions)
    ctx = step_context(scene)
    x, y, psi = states.unbind(-1)
    a, b = ctx.target_line.unbind(-1)
    margins = [((x - a - b * y) / torch.sqrt(1 + b**2)).abs().min()]
    margins.append((actions[..., 0].abs() - config.speed_floor).abs().min())
    for slot in PRECEDING_SLOTS:
        present = ctx.neighbour_mask[..., slot]
        dx = ctx.neighbour_pos[..., slot, 0] - x
        dy = ctx.neighbour_pos[..., slot, 1] - y
        ang = torch.atan2(
            torch.cos(psi) * dy - torch.sin(psi) * dx, torch.cos(psi) * dx + torch.sin(psi) * dy
        )
        for kink in (0.0, math.pi / 2):
            margins.append(torch.where(present, (ang.abs() - kink).abs(), math.inf).min())
    return min(float(m) for m in margins)


def summed_batch(scene1, config, norm, u):
    """(B, p) summed features of one scenario at B action sequences u (B, K, 2)."""
    return summed_features(u, scene1.select([0] * u.shape[0]), config, norm, FEATURE_NAMES)


def autograd_jacobian(scene1, config, norm, u):
    """(B, p, 2K) by autograd: independent of both implementations under test."""
    u = u.clone().requires_grad_(True)
    out = summed_batch(scene1, config, norm, u)
    rows = [
        torch.autograd.grad(out[:, j].sum(), u, retain_graph=True)[0] for j in range(out.shape[1])
    ]
    return torch.stack(rows, 1).reshape(u.shape[0], out.shape[1], -1)


def central_differences(fn, u, h):
    """(..., 2K) central differences of fn (B, K, 2) -> (B, ...) at u (K, 2) along each
    flattened entry of u."""
    k2 = u.numel()
    steps = torch.eye(k2, dtype=u.dtype).reshape(k2, *u.shape) * h
    return torch.movedim((fn(u + steps) - fn(u - steps)) / (2 * h), 0, -1)


CASES = [
    # (form, scene, slow)
    ("smooth", "lane change", False),
    ("paper", "lane change", False),
    ("smooth", "near neighbours", False),
    ("paper", "near neighbours", False),
    ("smooth", "crosses target centreline", False),
    ("paper", "stops short of the centreline", False),
    ("smooth", "partly masked", False),
    ("paper", "partly masked", False),
    ("smooth", "crawling", True),
    ("paper", "crawling", True),
]


@pytest.mark.parametrize("form, scene_name, slow", CASES)
def test_against_finite_differences(form, scene_name, slow):
    # The paper's phi_pz overflows where c_p z^2 exceeds the gap at crawling speed (the smooth
    # form floors it): the paper form is checked with the paper-sized c_p, c_f.
    paper_sized = {} if form == "smooth" else {"c_p": 50.0, "c_f": 50.0, "z_shrink": "subtract"}
    config = FeatureConfig(form=form, **paper_sized)
    scene = make_scene(scene_name)
    norm = fit_normaliser(scene, config)
    u = random_actions(scene, seed=len(scene_name), slow=slow)
    if form == "paper":
        assert kink_margin(scene, u, config) > 1e-3, (
            "test point too close to a kink of the paper form"
        )
    grad, hess = feature_derivatives(scene, u, config, norm, FEATURE_NAMES)
    assert grad.shape == (1, 7, 2 * K) and hess.shape == (1, 7, 2 * K, 2 * K)

    fd_grad = central_differences(lambda w: summed_batch(scene, config, norm, w), u[0], 1e-5)
    fd_hess = central_differences(lambda w: autograd_jacobian(scene, config, norm, w), u[0], 1e-5)
    for j, name in enumerate(FEATURE_NAMES):
        g_scale = grad[0, j].abs().max() + 1e-12
        h_scale = hess[0, j].abs().max() + 1e-12
        assert (grad[0, j] - fd_grad[j]).abs().max() <= 1e-6 * g_scale, name
        assert (hess[0, j] - fd_hess[j]).abs().max() <= 1e-6 * h_scale, name
    # The case must exercise the proximity features, or the check says little about them.
    assert (hess[0, 3].abs().max() > 0) and (hess[0, 4].abs().max() > 0)


def check_against_finite_differences(scene, config, u, features=FEATURE_NAMES):
    """G and H of ``features`` at u (1, K, 2) against central differences; returns G, H."""
    norm = fit_normaliser(scene, config)
    grad, hess = feature_derivatives(scene, u, config, norm, features)
    fd_grad = central_differences(lambda w: summed_batch(scene, config, norm, w), u[0], 1e-5)
    fd_hess = central_differences(lambda w: autograd_jacobian(scene, config, norm, w), u[0], 1e-5)
    for j, name in enumerate(features):
        g_scale = grad[0, j].abs().max() + 1e-12
        h_scale = hess[0, j].abs().max() + 1e-12
        assert (grad[0, j] - fd_grad[j]).abs().max() <= 1e-6 * g_scale, name
        assert (hess[0, j] - fd_hess[j]).abs().max() <= 1e-6 * h_scale, name
    return grad, hess


@pytest.mark.parametrize("z", [0.03, 0.05, 0.1, 0.2])
@pytest.mark.parametrize("z_shrink", ["ratio", "subtract"])
def test_finite_differences_where_the_gap_crosses_the_z_radius(z, z_shrink):
    # The origin-lane leader closes from 1.6 to about 0.5 radii sqrt(c_p) z over the horizon, so
    # the steps lie on both sides of the radius (the old soft floor was flat inside it).
    config = FeatureConfig(c_p=2e4, c_f=2e4, z_shrink=z_shrink)
    radius = math.sqrt(config.c_p) * z
    closing = 1.1 * radius / (K * 0.1)
    scene = lane_change_batch(
        n=1,
        k=K,
        seed=3,
        gaps=(1.6 * radius, -0.8 * radius, 1.4 * radius, -1.2 * radius),
        lateral=(0.0, 0.0, -LANE, -LANE),
        speeds=(20.0 - closing, 20.0 + closing, 20.0 - closing, 20.0 + closing),
        z_range=(z, z),
    )
    u = random_actions(scene, seed=1)
    states = rollout(scene.ego_states[:, 0], u)
    gap = (scene.neighbour_pos[0, 0, 1:] - states[0, :, :2]).norm(dim=-1)
    assert bool((gap < radius).any()) and bool((gap > radius).any())
    grad, _ = check_against_finite_differences(scene, config, u)
    assert grad[0, 5].abs().max() > 1e-3 * grad[0, 3].abs().max()  # phi_pz is not flat


@pytest.mark.parametrize("z_features", ["paper", "increment"])
def test_z_features_equal_phi_p_at_z_zero_and_differ_otherwise(z_features):
    config = FeatureConfig(z_features=z_features)
    for z, differs in ((0.0, False), (0.1, True)):
        scene = make_scene("near neighbours")
        scene = scene.with_z(torch.full_like(scene.z, z) * scene.neighbour_mask)
        u = random_actions(scene, seed=2)
        grad, hess = check_against_finite_differences(scene, config, u)
        for z_index, plain in ((5, 3), (6, 4)):
            if z_features == "increment":  # phi_pz - phi_p, phi_fz - phi_f: 0 at z = 0
                assert (grad[0, z_index].abs().max() > 1e-8) == differs
                assert (hess[0, z_index].abs().max() > 1e-8) == differs
            else:  # the same normaliser scale at z = 0, so the same derivatives
                same = torch.allclose(grad[0, z_index], grad[0, plain], rtol=1e-9, atol=1e-12)
                assert same != differs


def test_known_answers_for_speed_and_turn_rate():
    """phi_v = -(v - v_d)^2, phi_a = -omega^2 per step: G and H are diagonal and exact."""
    scene = make_scene("lane change", n=2)
    config = FeatureConfig()
    norm = fit_normaliser(scene, config)
    u = random_actions(scene, seed=1)
    grad, hess = feature_derivatives(scene, u, config, norm, ("phi_v", "phi_a"))
    s_v, s_a = norm.scale[1], norm.scale[2]
    v, omega = u[..., 0], u[..., 1]
    vd = scene.desired_speed[:, None]
    expected_g = torch.stack(
        [torch.stack([-2 * (v - vd) * s_v, 0 * v], -1), torch.stack([0 * v, -2 * omega * s_a], -1)],
        1,
    ).reshape(2, 2, 2 * K)
    torch.testing.assert_close(grad, expected_g, rtol=1e-12, atol=1e-12)
    on_v = torch.tensor([1.0, 0.0] * K, dtype=torch.float64)
    expected_h = torch.stack([torch.diag(-2 * s_v * on_v), torch.diag(-2 * s_a * (1 - on_v))])
    torch.testing.assert_close(hess, expected_h.expand(2, 2, 2 * K, 2 * K), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("form", ["smooth", "paper"])
def test_assembly_matches_torch_func_reference(form):
    config = FeatureConfig(form=form)
    k = 70
    scene = lane_change_batch(n=2, k=k, seed=7, gaps=(15.0, -12.0, 5.0, -6.0))
    norm = fit_normaliser(scene, config)
    u = random_actions(scene, seed=3)
    fast = feature_derivatives(scene, u, config, norm, FEATURE_NAMES, chunk_size=1)
    ref = feature_derivatives(scene, u, config, norm, FEATURE_NAMES, method="reference")
    for got, want in zip(fast, ref, strict=True):
        scale = want.flatten(2).abs().amax(-1)  # (N, p)
        err = (got - want).flatten(2).abs().amax(-1)
        assert (err <= 1e-9 * scale + 1e-300).all(), (err / scale).max()
    assert (fast[1] - fast[1].transpose(-1, -2)).abs().max() <= 1e-12 * fast[1].abs().max()


def test_feature_selection_order_and_chunks(monkeypatch):
    scene = make_scene("near neighbours", n=3, seed=5)
    config = FeatureConfig()
    norm = fit_normaliser(scene, config)
    u = random_actions(scene, seed=4)
    g_all, h_all = feature_derivatives(scene, u, config, norm, FEATURE_NAMES, chunk_size=64)
    g_sel, h_sel = feature_derivatives(scene, u, config, norm, ("phi_fz", "phi_d"))
    torch.testing.assert_close(g_sel, g_all[:, [6, 0]], rtol=0, atol=1e-14)
    torch.testing.assert_close(h_sel, h_all[:, [6, 0]], rtol=0, atol=1e-14)
    # Blocks of local derivatives that do not line up with the assembly chunks.
    monkeypatch.setattr(derivatives, "LOCAL_BLOCK", 2)
    g_chunked, h_chunked = feature_derivatives(scene, u, config, norm, FEATURE_NAMES, chunk_size=1)
    torch.testing.assert_close(g_chunked, g_all, rtol=0, atol=1e-14)
    torch.testing.assert_close(h_chunked, h_all, rtol=0, atol=1e-14)


def test_reward_gradient_and_hessian_are_linear_in_theta():
    """g = G^T theta and H_R = sum_j theta_j H_j against autograd on LinearReward.total."""
    scene = make_scene("near neighbours", n=1, k=6)
    config = FeatureConfig()
    norm = fit_normaliser(scene, config)
    theta = torch.tensor([0.3, 1.0, 2.0, 0.7, 1.5, 0.2, 0.9], dtype=torch.float64)
    reward = LinearReward(theta, FEATURE_NAMES, config, norm)
    u = random_actions(scene, seed=2)
    grad, hess = feature_derivatives(scene, u, config, norm, FEATURE_NAMES)

    def total(flat):
        return reward.total(flat.reshape(1, 6, 2), scene).sum()

    flat = u.reshape(-1)
    torch.testing.assert_close(
        torch.einsum("npd,p->nd", grad, theta)[0], torch.func.grad(total)(flat)
    )
    torch.testing.assert_close(
        torch.einsum("npde,p->nde", hess, theta)[0], torch.func.hessian(total)(flat)
    )


def test_bad_method_and_chunk_size():
    scene = make_scene("lane change")
    config = FeatureConfig()
    norm = fit_normaliser(scene, config)
    with pytest.raises(ConfigError, match="method"):
        feature_derivatives(scene, scene.ego_actions, config, norm, FEATURE_NAMES, method="jax")
    with pytest.raises(ConfigError, match="chunk_size"):
        feature_derivatives(scene, scene.ego_actions, config, norm, FEATURE_NAMES, chunk_size=0)
    with pytest.raises(ConfigError, match="unknown features"):
        feature_derivatives(scene, scene.ego_actions, config, norm, ("phi_q",))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_runs_on_cuda_like_on_cpu():
    scene = make_scene("near neighbours", n=2)
    config = FeatureConfig()
    norm = fit_normaliser(scene, config)
    cpu = feature_derivatives(scene, scene.ego_actions, config, norm, FEATURE_NAMES)
    gpu = feature_derivatives(
        scene.to("cuda"), scene.ego_actions.cuda(), config, norm, FEATURE_NAMES
    )
    for a, b in zip(cpu, gpu, strict=True):
        assert b.device.type == "cuda"
        torch.testing.assert_close(b.cpu(), a, rtol=1e-10, atol=1e-12)
