"""The field of the lane-keeping and target-lane follower features over ego positions.

Notation: X lateral and Y longitudinal grid points, P = X * Y ego positions, F chosen
features. Scenario frame of docs/method/conventions.md: x lateral (growing to the right of
travel), y longitudinal, heading psi = pi/2 along +y. The ego starts on the origin-lane
centreline x = 0 and changes to the left: the target centreline is x = -w.

One hand-built scene with a single neighbour, the target-lane follower at
(-w, -follower_gap) driving at ``follower_speed`` with unpredictability ``z_f``, is evaluated
at every grid position of the ego with the raw (unnormalised) features of
:mod:`unpred.reward.features` (``features_at`` on the scene's ``step_context``, the code the
IRL and the planner run), and differentiated by autograd in x and y. The point is the sign of
d phi_f / dx: phi_f = -h2 exp(-r / (t_f v_f)^2) with h2 = d^2 / w^2 (d the signed distance
to the target centreline, r the squared gap to the follower) has

    d phi_f / dd = -(2 d / w^2) E (1 - d^2 g'(r) / (t_f v_f)^2),   E = exp(-g(r) / (t_f v_f)^2)

(follower on the centreline, g the z shrink of phi_fz, g' = 1 for phi_f): toward the target
centreline wherever |d| < t_f v_f / sqrt(g'), i.e. everywhere in a lane change at traffic
speed. The follower terms therefore pull the ego into the follower's lane; only the
longitudinal part pushes it away from the follower, and with z_shrink "floor" inside the
radius sqrt(c_f) z_f that part vanishes (docs/method/feature_field.md).

    python -m unpred.experiments.feature_field out=docs/figures/feature_field.png \\
        [follower_gap=10] [follower_speed=20] [z_f=0.1] [c_f=2e4,3e5] [z_shrinks=ratio,floor]

prints the gradients at the reference points as a Markdown table and writes the figure.
Exit status 2 with one line on stderr for an unknown key or a bad value.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from matplotlib import colors as mcolors
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from unpred.data.scenarios import NEIGHBOUR_SLOTS, TARGET_FOLLOWER_SLOT, ScenarioBatch
from unpred.evaluation.plots import save_figure
from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    FeatureConfig,
    StepContext,
    feature_indices,
    features_at,
    step_context,
)
from unpred.utils.cli import exits_cleanly
from unpred.utils.errors import ConfigError

HEADING = math.pi / 2  # driving along +y


@dataclass(frozen=True)
class FieldConfig:
    """The scene, the settings compared and the output of the feature-field figure.

    - out = "feature_field.png": where the PNG goes.
    - follower_gap = 10 m: the target-lane follower is this far behind the ego's start.
    - follower_speed = 20 m/s, ego_speed = 20 m/s, lane_width = 3.7 m: highway values.
    - z_f = 0.1 m: the follower's unpredictability for phi_fz (a clearly erratic one: the
      synthetic world's erratic neighbours average 0.04-0.05 m).
    - c_f = (2e4, 3e5): the default and the value that makes the z features distinct in the
      synthetic worlds (docs/method/features.md).
    - z_shrinks = ("ratio", "floor"): values of ``features.z_shrink`` compared for phi_fz.
    """

    out: str = "feature_field.png"
    follower_gap: float = 10.0
    follower_speed: float = 20.0
    ego_speed: float = 20.0
    lane_width: float = 3.7
    z_f: float = 0.1
    c_f: tuple[float, ...] = (2.0e4, 3.0e5)
    z_shrinks: tuple[str, ...] = ("ratio", "floor")

    def __post_init__(self) -> None:
        for name in ("follower_speed", "ego_speed", "lane_width"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"feature_field.{name} must be > 0, got {getattr(self, name)}")
        if not self.z_f >= 0:
            raise ConfigError(f"feature_field.z_f must be >= 0, got {self.z_f}")
        if not self.c_f or any(not c >= 0 for c in self.c_f):
            raise ConfigError(f"feature_field.c_f must be a non-empty list of >= 0, got {self.c_f}")
        if not self.z_shrinks:
            raise ConfigError("feature_field.z_shrinks must not be empty")


class FeatureField(NamedTuple):
    """Features and their gradients on a grid: values, grad_x, grad_y all (F, Y, X).

    xs (X,), ys (Y,) are the ego positions; ``features`` names the F rows.
    """

    features: tuple[str, ...]
    xs: torch.Tensor
    ys: torch.Tensor
    values: torch.Tensor
    grad_x: torch.Tensor
    grad_y: torch.Tensor


class Setting(NamedTuple):
    """One panel and one block of rows: ``feature`` under ``config`` with the follower's z."""

    label: str
    feature: str
    config: FeatureConfig
    z_f: float


def follower_scene(cfg: FieldConfig, z_f: float) -> ScenarioBatch:
    """One scenario of one step whose only neighbour is the target-lane follower.

    The ego starts at (0, 0) heading along +y at ``ego_speed``; the follower sits at
    (-w, -follower_gap) at steps 0 and 1 with speed ``follower_speed`` and z = ``z_f``; the
    target centreline is x = -w, the origin centreline x = 0.
    """
    f64 = dict(dtype=torch.float64)
    m = len(NEIGHBOUR_SLOTS)
    x0 = torch.tensor([[0.0, 0.0, HEADING]], **f64)
    actions = torch.tensor([[[cfg.ego_speed, 0.0]]], **f64)
    pos = torch.zeros(1, m, 2, 2, **f64)
    speed = torch.zeros(1, m, 2, **f64)
    z = torch.zeros(1, m, 2, **f64)
    mask = torch.zeros(1, m, 2, dtype=torch.bool)
    f = TARGET_FOLLOWER_SLOT
    pos[0, f, :] = torch.tensor([-cfg.lane_width, -cfg.follower_gap], **f64)
    speed[0, f, :], z[0, f, :], mask[0, f, :] = cfg.follower_speed, z_f, True
    ids = torch.full((1, m), -1, dtype=torch.int64)
    ids[0, f] = 1
    return ScenarioBatch(
        ego_states=torch.cat([x0[:, None], rollout(x0, actions)], dim=1),
        ego_actions=actions,
        neighbour_pos=pos,
        neighbour_speed=speed,
        neighbour_mask=mask,
        neighbour_ids=ids,
        target_line=torch.tensor([[-cfg.lane_width, 0.0]], **f64),
        origin_line=torch.zeros(1, 2, **f64),
        lane_width=torch.tensor([cfg.lane_width], **f64),
        desired_speed=torch.tensor([cfg.follower_speed], **f64),
        ego_ids=torch.zeros(1, dtype=torch.int64),
        start_frame=torch.zeros(1, dtype=torch.int64),
        lc_frame=torch.zeros(1, dtype=torch.int64),
        direction=torch.full((1,), -1, dtype=torch.int64),
        offset=torch.zeros(1, 2, **f64),
        z=z,
        dataset=["feature_field"],
        period=["t0"],
        split="",
    )


def feature_field(
    xs: torch.Tensor,
    ys: torch.Tensor,
    scene: ScenarioBatch,
    config: FeatureConfig,
    features: tuple[str, ...],
) -> FeatureField:
    """Raw ``features`` of the ego at every (x, y) of the grid, heading +y at the scene's speed.

    Args:
        xs: (X,) lateral positions; ys: (Y,) longitudinal positions.
        scene: one scenario of one step (:func:`follower_scene`); its neighbours at step 1
            are those every grid point sees.
        config: feature hyperparameters.
        features: names from ``FEATURE_NAMES``.

    Returns:
        the field, values and gradients (F, Y, X) float64; the gradients are exact (autograd),
        one backward pass per feature since the grid points do not interact.
    """
    assert scene.num_scenarios == 1 and scene.horizon == 1, (scene.num_scenarios, scene.horizon)
    columns = feature_indices(features)
    xs, ys = xs.to(torch.float64), ys.to(torch.float64)
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")  # (Y, X)
    points = grid_x.numel()
    states = torch.stack(
        [grid_x.flatten(), grid_y.flatten(), torch.full((points,), HEADING, dtype=torch.float64)],
        dim=-1,
    ).requires_grad_(True)  # (P, 3)
    actions = scene.ego_actions[0, 0].expand(points, 2)  # (P, 2)
    one = step_context(scene)  # leading dims (1, 1)
    ctx = StepContext(*(t[0, 0].expand(points, *t.shape[2:]) for t in one))
    phi = features_at(states, actions, ctx, config)[:, columns]  # (P, F)
    grads = [
        torch.autograd.grad(phi[:, j].sum(), states, retain_graph=j + 1 < len(columns))[0]
        for j in range(len(columns))
    ]
    shape = (len(columns), *grid_x.shape)
    grad = torch.stack(grads)  # (F, P, 3)
    return FeatureField(
        features=tuple(features),
        xs=xs,
        ys=ys,
        values=phi.detach().T.reshape(shape),
        grad_x=grad[..., 0].reshape(shape),
        grad_y=grad[..., 1].reshape(shape),
    )


def settings(cfg: FieldConfig) -> list[Setting]:
    """phi_d, phi_f (default features), then phi_fz for every (c_f, z_shrink) at z = z_f."""
    base = FeatureConfig()
    rows = [Setting("phi_d", "phi_d", base, 0.0), Setting("phi_f", "phi_f", base, 0.0)]
    for c_f in cfg.c_f:
        for shrink in cfg.z_shrinks:
            label = f"phi_fz c_f={c_f:g} {shrink} z_f={cfg.z_f:g}"
            rows.append(Setting(label, "phi_fz", replace(base, c_f=c_f, z_shrink=shrink), cfg.z_f))
    return rows


def reference_points(cfg: FieldConfig) -> dict[str, tuple[float, float]]:
    """(x, y) of the ego at its start, mid-crossing, and mid-crossing half-way to the follower."""
    mid = -cfg.lane_width / 2
    return {
        "start": (0.0, 0.0),
        "mid": (mid, 0.0),
        "mid, closer": (mid, -cfg.follower_gap / 2),
    }


class Gradient(NamedTuple):
    """One feature under one setting at one point: value and d/dx, d/dy (per m)."""

    setting: str
    point: str
    value: float
    d_dx: float
    d_dy: float


def reference_gradients(cfg: FieldConfig) -> list[Gradient]:
    """The raw features and their gradients at :func:`reference_points` for every setting."""
    out = []
    for setting in settings(cfg):
        scene = follower_scene(cfg, setting.z_f)
        for name, (x, y) in reference_points(cfg).items():
            field = feature_field(
                torch.tensor([x]), torch.tensor([y]), scene, setting.config, (setting.feature,)
            )
            out.append(
                Gradient(
                    setting.label,
                    name,
                    field.values.item(),
                    field.grad_x.item(),
                    field.grad_y.item(),
                )
            )
    return out


def gradient_table(rows: list[Gradient], cfg: FieldConfig) -> str:
    """Markdown: one row a setting, d/dx and d/dy at each reference point."""
    points = reference_points(cfg)
    head = "| feature (raw) | " + " | ".join(
        f"{name} ({x:g}, {y:g}): d/dx, d/dy" for name, (x, y) in points.items()
    )
    lines = [head + " |", "|---|" + "---|" * len(points)]
    for label in dict.fromkeys(r.setting for r in rows):
        cells = [f"{r.d_dx:+.3g}, {r.d_dy:+.3g}" for r in rows if r.setting == label]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_fields(cfg: FieldConfig, x_points: int = 45, y_points: int = 121) -> Figure:
    """One column a setting: the raw feature with its gradient (top), and d/dy (bottom).

    x runs horizontally (target lane on the left, as seen from above with travel upward) and
    y vertically. The arrows of every panel share one scale, so their lengths compare across
    panels; both components are drawn to the same screen scale (angles "uv"), so an arrow's
    slope is the true ratio of d/dy to d/dx although the axes are not to scale. The bottom row
    shares one symmetric-log colour scale (linear below 1e-4 per m), so an exact 0 is white.
    """
    w = cfg.lane_width
    xs = torch.linspace(-1.5 * w, 0.15 * w, x_points, dtype=torch.float64)
    ys = torch.linspace(-30.0, 30.0, y_points, dtype=torch.float64)
    panels = []
    for setting in settings(cfg):
        scene = follower_scene(cfg, setting.z_f)
        panels.append((setting, feature_field(xs, ys, scene, setting.config, (setting.feature,))))
    largest = max(torch.hypot(f.grad_x, f.grad_y).max().item() for _, f in panels)
    largest_dy = max(f.grad_y.abs().max().item() for _, f in panels)
    dy_norm = mcolors.SymLogNorm(linthresh=1e-4, vmin=-largest_dy, vmax=largest_dy, base=10)
    fig = Figure(figsize=(2.05 * len(panels), 10.0), dpi=72, layout="constrained")
    axes = fig.subplots(2, len(panels), sharex=True, sharey=True, squeeze=False)
    step_x, step_y = max(1, x_points // 7), max(1, y_points // 15)
    gx, gy = np.meshgrid(xs.numpy(), ys.numpy())
    sub = (slice(None, None, step_y), slice(None, None, step_x))
    for column, (setting, f) in enumerate(panels):
        top, bottom = axes[0, column], axes[1, column]
        filled = top.contourf(gx, gy, f.values[0].numpy(), levels=14, cmap="viridis")
        bar = fig.colorbar(filled, ax=top, location="bottom", shrink=0.9)
        bar.locator = MaxNLocator(4)
        bar.update_ticks()
        top.quiver(
            gx[sub],
            gy[sub],
            f.grad_x[0].numpy()[sub],
            f.grad_y[0].numpy()[sub],
            angles="uv",
            scale_units="inches",
            scale=largest / 0.35,  # the largest gradient of all panels is 0.35 inch long
            width=0.008,
            color="black",
        )
        shaded = bottom.pcolormesh(gx, gy, f.grad_y[0].numpy(), norm=dy_norm, cmap="RdBu_r")
        top.set_title(setting.label.replace(" c_f", "\nc_f").replace(" z_f", "\nz_f"), fontsize=9)
        bottom.set_title(f"d {setting.feature} / dy (per m)", fontsize=9)
        for ax in (top, bottom):
            _decorate(ax, cfg, setting)
            ax.set_xlim(xs[0].item(), xs[-1].item())
            ax.set_ylim(ys[0].item(), ys[-1].item())
            ax.tick_params(labelsize=8)
        bottom.set_xlabel("x lateral (m)", fontsize=9)
    fig.colorbar(shaded, ax=axes[1, :].tolist(), location="bottom", shrink=0.5)
    for row in axes:
        row[0].set_ylabel("y longitudinal (m)", fontsize=9)
    fig.suptitle(
        f"Raw features; red square: the follower, {cfg.follower_gap:g} m behind the ego's start "
        f"in the target lane (dashed) at {cfg.follower_speed:g} m/s; dotted: origin lane;\n"
        "crosses: reference points; red circle: radius sqrt(c_f) z_f. Top: value and gradient "
        "(one arrow scale for all panels).\nBottom: d/dy, red = higher further ahead.",
        fontsize=10,
    )
    return fig


def _decorate(ax: Axes, cfg: FieldConfig, setting: Setting) -> None:
    """Lane centrelines, the follower, the reference points and the shrink radius."""
    w = cfg.lane_width
    ax.axvline(-w, color="k", ls="--", lw=0.8)
    ax.axvline(0.0, color="k", ls=":", lw=0.8)
    ax.plot([-w], [-cfg.follower_gap], "s", color="tab:red", ms=7)
    ax.plot(*zip(*reference_points(cfg).values(), strict=True), "x", color="tab:orange", ms=7)
    if setting.feature == "phi_fz" and setting.z_f > 0:
        radius = math.sqrt(setting.config.c_f) * setting.z_f
        angle = np.linspace(0.0, 2 * np.pi, 400)
        ax.plot(
            -w + radius * np.cos(angle),
            -cfg.follower_gap + radius * np.sin(angle),
            color="tab:red",
            lw=0.9,
        )


def parse_args(argv: list[str]) -> FieldConfig:
    """``key=value`` arguments into a :class:`FieldConfig`; lists are comma-separated."""
    known = {f.name: f for f in fields(FieldConfig)}
    values: dict[str, object] = {}
    for arg in argv:
        key, sep, text = arg.partition("=")
        if not sep:
            raise ConfigError(f"feature_field: expected key=value, got {arg!r}")
        if key not in known:
            raise ConfigError(f"feature_field: unknown key {key!r}; known: {sorted(known)}")
        kind = known[key].type
        try:
            if kind == "str":
                values[key] = text
            elif kind == "float":
                values[key] = float(text)
            elif kind == "tuple[float, ...]":
                values[key] = tuple(float(t) for t in text.split(","))
            else:
                values[key] = tuple(t for t in text.split(",") if t)
        except ValueError:
            raise ConfigError(f"feature_field.{key}: not a number: {text!r}") from None
    return FieldConfig(**values)


@exits_cleanly
def run(argv: list[str]) -> Path:
    """Print the gradient table, write the figure; returns its path."""
    cfg = parse_args(argv)
    settings(cfg)  # a bad z_shrink fails here, before any work
    print(gradient_table(reference_gradients(cfg), cfg))
    return save_figure(plot_fields(cfg), cfg.out)


if __name__ == "__main__":
    run(sys.argv[1:])
