"""The feature field: values against compute_features, autograd against finite differences,
the sign of the follower terms' lateral pull, the floor's missing longitudinal push, the CLI."""

import math
from dataclasses import replace

import pytest
import torch
from scenario_factory import scene_from_parts

from unpred.experiments.feature_field import (
    FieldConfig,
    feature_field,
    follower_scene,
    reference_gradients,
    run,
)
from unpred.reward.features import FEATURE_NAMES, FeatureConfig, compute_features
from unpred.utils.errors import ConfigError

CFG = FieldConfig()
W = CFG.lane_width
FOLLOWER = (-W, -CFG.follower_gap)
SPREAD = (FeatureConfig().t_f * CFG.follower_speed) ** 2  # (t_f v_f)^2, m^2
UP = math.pi / 2


def independent_features(x: float, y: float, z_f: float, config: FeatureConfig) -> torch.Tensor:
    """(7,) compute_features of the ego at (x, y) with the follower, built from parts here."""
    f64 = dict(dtype=torch.float64)
    pos = torch.zeros(1, 4, 2, 2, **f64)
    pos[0, 3, :] = torch.tensor(FOLLOWER, **f64)
    speed = torch.zeros(1, 4, 2, **f64)
    speed[0, 3, :] = CFG.follower_speed
    z = torch.zeros(1, 4, 2, **f64)
    z[0, 3, :] = z_f
    mask = torch.zeros(1, 4, 2, dtype=torch.bool)
    mask[0, 3, :] = True
    actions = torch.tensor([[[CFG.ego_speed, 0.0]]], **f64)
    scene = scene_from_parts(
        torch.tensor([[0.0, 0.0, UP]], **f64),
        actions,
        pos,
        speed,
        mask,
        z,
        torch.tensor([[-W, 0.0]], **f64),
        torch.tensor([W], **f64),
        torch.tensor([CFG.follower_speed], **f64),
    )
    states = torch.tensor([[[x, y, UP]]], **f64)
    return compute_features(states, actions, scene, config)[0, 0]


XS = torch.tensor([0.4, 0.0, -1.85, -3.0, -5.0], dtype=torch.float64)
YS = torch.tensor([-27.0, -10.0, -4.0, 0.0, 22.0], dtype=torch.float64)


@pytest.mark.parametrize("z_shrink", ["ratio", "floor", "subtract"])
def test_the_field_is_compute_features_at_every_grid_point(z_shrink):
    config = FeatureConfig(c_f=3.0e5, z_shrink=z_shrink)
    field = feature_field(XS, YS, follower_scene(CFG, 0.1), config, FEATURE_NAMES)
    assert field.values.shape == (7, len(YS), len(XS))
    for i, y in enumerate(YS.tolist()):
        for j, x in enumerate(XS.tolist()):
            expected = independent_features(x, y, 0.1, config)
            torch.testing.assert_close(field.values[:, i, j], expected, rtol=1e-12, atol=1e-12)
    assert field.values[FEATURE_NAMES.index("phi_f")].abs().max() > 0.1  # the follower is seen


@pytest.mark.parametrize(
    "config",
    [
        FeatureConfig(),
        FeatureConfig(c_f=3.0e5, z_shrink="ratio"),
        FeatureConfig(c_f=2.0e4, z_shrink="floor"),
        FeatureConfig(form="paper", z_shrink="subtract", c_f=50.0),
    ],
)
def test_the_gradient_field_matches_finite_differences(config):
    names = ("phi_d", "phi_f", "phi_fz")
    scene = follower_scene(CFG, 0.1)
    xs, ys = XS[:-1] + 0.013, YS + 0.017  # off the symmetry lines and the kinks of the paper form
    field = feature_field(xs, ys, scene, config, names)
    h = 1e-5
    plus_x, minus_x = (feature_field(xs + s, ys, scene, config, names) for s in (h, -h))
    plus_y, minus_y = (feature_field(xs, ys + s, scene, config, names) for s in (h, -h))
    fd_x = (plus_x.values - minus_x.values) / (2 * h)
    fd_y = (plus_y.values - minus_y.values) / (2 * h)
    torch.testing.assert_close(field.grad_x, fd_x, rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(field.grad_y, fd_y, rtol=1e-6, atol=1e-9)
    assert field.grad_y.abs().max() > 1e-3  # the longitudinal part is not trivially 0


def pulls_toward_target(grad_x: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """True where the x-gradient points from x toward the target centreline x = -w."""
    return grad_x * (x + W) < 0


# Mid-crossing positions with the follower close (within 12 m longitudinally).
CROSSING_X = torch.linspace(-W + 0.3, 0.5, 9, dtype=torch.float64)
CLOSE_Y = torch.linspace(FOLLOWER[1] - 12.0, FOLLOWER[1] + 12.0, 13, dtype=torch.float64)


def test_phi_f_pulls_the_ego_into_the_target_lane_where_the_follower_is_close():
    """h2 = d^2 / w^2 shrinks toward the target line, and its pull beats the proximity term's
    lateral push: d phi_f / dd = -(2 d / w^2) E (1 - d^2 / (t_f v_f)^2) with the follower on
    the centreline. A gate that grew toward the target lane would flip the sign."""
    field = feature_field(
        CROSSING_X, CLOSE_Y, follower_scene(CFG, 0.0), FeatureConfig(), ("phi_f",)
    )
    grid_y, grid_x = torch.meshgrid(CLOSE_Y, CROSSING_X, indexing="ij")
    assert pulls_toward_target(field.grad_x[0], grid_x).all()
    d = grid_x + W
    near = torch.exp(-(d**2 + (grid_y - FOLLOWER[1]) ** 2) / SPREAD)
    closed_form = -(2 * d / W**2) * near * (1 - d**2 / SPREAD)
    torch.testing.assert_close(field.grad_x[0], closed_form, rtol=1e-10, atol=1e-12)

    # The check itself tells the two apart: the same proximity term gated by 1 - h2, a gate
    # that grows toward the target lane, pushes the ego out of it everywhere on this grid.
    x = grid_x.clone().requires_grad_(True)
    gap2 = (x + W) ** 2 + (grid_y - FOLLOWER[1]) ** 2
    flipped = -(1 - (x + W) ** 2 / W**2) * torch.exp(-gap2 / SPREAD)
    (grad_flipped,) = torch.autograd.grad(flipped.sum(), x)
    assert not pulls_toward_target(grad_flipped, grid_x).any()


@pytest.mark.parametrize("z_shrink", ["ratio", "floor"])
@pytest.mark.parametrize("c_f", [2.0e4, 3.0e5])
def test_phi_fz_pulls_into_the_target_lane_at_least_as_hard_as_phi_f(z_shrink, c_f):
    config = FeatureConfig(c_f=c_f, z_shrink=z_shrink)
    names = ("phi_f", "phi_fz")
    field = feature_field(CROSSING_X, CLOSE_Y, follower_scene(CFG, 0.1), config, names)
    grid_x = torch.meshgrid(CLOSE_Y, CROSSING_X, indexing="ij")[1]
    assert pulls_toward_target(field.grad_x[1], grid_x).all()
    # z makes the follower look closer, so the pull grows: |d phi_fz/dx| >= |d phi_f/dx|.
    assert (field.grad_x[1].abs() >= field.grad_x[0].abs() - 1e-12).all()
    assert (field.grad_x[1].abs() <= 2 * grid_x.add(W).abs() / W**2 + 1e-12).all()  # E <= 1


def test_at_z_zero_phi_fz_is_phi_f():
    """Exactly for the ratio; for the floor beyond its softplus width (20 eps_gap2 = 20 m^2),
    since the floor also softens the squared gap at contact when z = 0."""
    grid_y, grid_x = torch.meshgrid(YS, XS, indexing="ij")
    beyond = (grid_x - FOLLOWER[0]) ** 2 + (grid_y - FOLLOWER[1]) ** 2 > 20.0
    assert not beyond.all()
    for z_shrink, where in (("ratio", torch.ones_like(beyond)), ("floor", beyond)):
        config = FeatureConfig(c_f=3.0e5, z_shrink=z_shrink)
        field = feature_field(XS, YS, follower_scene(CFG, 0.0), config, ("phi_f", "phi_fz"))
        for part in (field.values, field.grad_x, field.grad_y):
            torch.testing.assert_close(part[1][where], part[0][where], rtol=1e-12, atol=1e-12)


def test_the_floor_has_no_longitudinal_push_inside_the_radius():
    """Ahead of the follower phi_f rises further ahead (d/dy > 0); phi_fz with the floor is
    flat in y inside sqrt(c_f) z_f (55 m at 3e5, 0.1 m); the ratio keeps a push, smaller than
    phi_f's within 12 m of the follower (where the shrunk gap is nearly contact)."""
    ahead = torch.linspace(FOLLOWER[1] + 2.0, 25.0, 12, dtype=torch.float64)
    xs = torch.tensor([-2.5, -1.85, 0.0], dtype=torch.float64)
    names = ("phi_f", "phi_fz")
    scene = follower_scene(CFG, 0.1)
    floor = feature_field(xs, ahead, scene, FeatureConfig(c_f=3.0e5, z_shrink="floor"), names)
    ratio = feature_field(xs, ahead, scene, FeatureConfig(c_f=3.0e5, z_shrink="ratio"), names)
    assert (floor.grad_y[0] > 1e-4).all()
    assert floor.grad_y[1].abs().max() < 1e-20
    assert (ratio.grad_y[1] > 0).all()
    close = ahead <= FOLLOWER[1] + 12.0
    assert close.sum() >= 3
    assert (ratio.grad_y[1][close] < floor.grad_y[0][close]).all()


def test_the_reference_numbers_have_their_known_values():
    rows = {(r.setting, r.point): r for r in reference_gradients(CFG)}
    # At the start (d = w) inside the radius the floored phi_fz is -h2 with h2 = 1: -2 / w.
    floor = rows[("phi_fz c_f=300000 floor z_f=0.1", "start")]
    assert floor.value == pytest.approx(-1.0, abs=1e-12)
    assert floor.d_dx == pytest.approx(-2.0 / W, rel=1e-12)
    assert floor.d_dy == pytest.approx(0.0, abs=1e-20)
    # phi_d = -exp(d_s / w) with the smooth |d|: d_s = sqrt(d^2 + eps^2) - eps.
    eps = FeatureConfig().eps_distance
    d_s = math.sqrt(W**2 + eps**2) - eps
    phi_d = rows[("phi_d", "start")]
    assert phi_d.d_dx == pytest.approx(-math.exp(d_s / W) / W * W / math.hypot(W, eps), rel=1e-12)
    assert len(rows) == 6 * 3


def test_the_command_line_prints_the_table_and_writes_a_png(tmp_path, capsys):
    out = tmp_path / "field.png"
    assert run([f"out={out}", "c_f=3e5", "z_shrinks=floor"]) == out
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "| phi_fz c_f=300000 floor z_f=0.1 |" in printed
    assert "c_f=20000" not in printed


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["colour=red"], "unknown key 'colour'"),
        (["z_f=high"], "feature_field.z_f: not a number"),
        (["z_f=-1"], "feature_field.z_f must be >= 0"),
        (["z_shrinks=squash"], "features.z_shrink must be one of"),
        (["out"], "expected key=value"),
    ],
)
def test_a_bad_argument_exits_2_with_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        run(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_the_settings_validate():
    with pytest.raises(ConfigError, match="feature_field.c_f"):
        replace(CFG, c_f=())
