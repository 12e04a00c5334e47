"""The paper's figures: scenario snapshots, mean +- 3 sigma state bands, scenario animations.

Notation: N scenarios, K action steps, M = 4 neighbour slots; states x = (x, y, psi) in the
scenario frame of docs/method/conventions.md (x lateral, growing to the right of travel; y
longitudinal; psi from +x, ~pi/2 driving straight). ``plans`` maps a reward model's name
("baseline", "unpredictability", ...) to its planned states (N, K+1, 3), laid out as
``ScenarioBatch.ego_states``.

Snapshot axes: longitudinal y runs horizontally (travel to the right) and lateral x
vertically, with the vertical axis inverted so that the right-hand side of the direction of
travel is drawn below, as a driver would see the road from above. Aspect is equal, so
rectangles and distances are true to scale.

Everything is drawn on ``matplotlib.figure.Figure`` objects with the Agg canvas, never through
pyplot's global state, so nothing opens a window and a figure is freed once dropped. Files are
written atomically: a killed run leaves either the old file or the new one.
"""

from __future__ import annotations

import io
import logging
import math
import os
import sys
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from matplotlib import colors as mcolors
from matplotlib.animation import PillowWriter
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon
from torch import Tensor

from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.data.tracks import DT
from unpred.utils.artefacts import atomic_write_bytes
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

COLOURS = {
    "human": "tab:blue",
    "baseline": "tab:red",
    "unpredictability": "tab:green",
    "neighbour": "tab:gray",
    "unpredictable": "tab:orange",
}
"""Colour of each role; reward models not named here get :data:`_SPARE_COLOURS` in order."""

_SPARE_COLOURS = (
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "black",
    "gold",
    "navy",
    "magenta",
    "teal",
)

# Drawing defaults, in metres unless said.
CAR_LENGTH = 4.5
CAR_WIDTH = 1.8
WINDOW_BEHIND = 30.0  # visible road behind the human ego
WINDOW_AHEAD = 60.0  # and ahead of it
HISTORY_ALPHA = 0.9  # opacity of the newest history segment; older ones fade linearly to 0
HISTORY_WIDTH = 2.5  # points
PLAN_ALPHA = 0.6  # planned egos are translucent so the human and other plans show through
SNAPSHOT_WIDTH_IN = 12.0
SNAPSHOT_DPI = 120
ANIMATION_DPI = 80
MIN_MOTION = 0.05  # m per step below which a neighbour's heading is taken from the road


# --------------------------------------------------------------------------- colours


def model_colours(names: Iterable[str]) -> dict[str, str]:
    """A colour for each reward model: :data:`COLOURS` where named, else distinct spares."""
    names = list(names)
    taken = {mcolors.to_hex(c) for c in COLOURS.values()}
    spares = (c for c in _SPARE_COLOURS if mcolors.to_hex(c) not in taken)
    out = {}
    for name in names:
        if name in COLOURS:
            out[name] = COLOURS[name]
            continue
        spare = next(spares, None)
        if spare is None:
            raise ConfigError(
                f"more than {len(_SPARE_COLOURS)} unnamed reward models to colour: {names}"
            )
        out[name] = spare
    return out


# --------------------------------------------------------------------------- input checks


def _check_index(scene: ScenarioBatch, index: int) -> None:
    if not 0 <= index < scene.num_scenarios:
        raise ConfigError(f"scenario index {index} is outside 0..{scene.num_scenarios - 1}")


def _check_step(scene: ScenarioBatch, step: int) -> None:
    if not 0 <= step <= scene.horizon:
        raise ConfigError(f"step {step} is outside 0..{scene.horizon} (K = {scene.horizon})")


def _check_states(
    states: Tensor, expected: tuple[int, ...], name: str, only: int | None = None
) -> None:
    """``states`` must be ``expected`` (N, K+1, 3) and finite; a NaN plan is a failed plan.

    With ``only``, finiteness is checked for that scenario alone: one failed plan elsewhere in
    the batch should not stop a snapshot of this one.
    """
    if tuple(states.shape) != expected:
        raise DataError(
            f"states of {name!r} are {tuple(states.shape)}, expected {expected} (N, K+1, 3)",
            column=name,
        )
    rows = torch.arange(states.shape[0]) if only is None else torch.tensor([only])
    finite = torch.isfinite(states[rows]).all(dim=2).all(dim=1)
    bad = rows[~finite]
    if bad.numel():
        raise DataError(
            f"states of {name!r} are not finite in {bad.numel()} scenario(s)",
            row=int(bad[0]) + 1,
            column=name,
        )


def _check_plans(
    plans: Mapping[str, Tensor], expected: tuple[int, ...], only: int | None = None
) -> None:
    for name, states in plans.items():
        if name in ("human", "neighbour", "unpredictable"):
            raise ConfigError(f"{name!r} is a role, not a reward model name")
        _check_states(states, expected, name, only)


# --------------------------------------------------------------------------- geometry


def most_unpredictable_slot(scene: ScenarioBatch, index: int) -> int | None:
    """The neighbour slot (0..M-1) of scenario ``index`` with the largest mean z.

    The mean of each slot is over the steps where that neighbour is present; slots never
    present are skipped. None when no neighbour is present or every present z is 0 (z not
    computed yet). Ties go to the lower slot.
    """
    _check_index(scene, index)
    mask = scene.neighbour_mask[index]  # (M, K+1)
    z = torch.where(mask, scene.z[index].double(), 0.0)
    count = mask.sum(dim=1)
    present = count > 0
    if not present.any() or not (z[present] != 0).any():
        return None
    mean = torch.where(present, z.sum(dim=1) / count.clamp(min=1), -math.inf)
    return int(torch.argmax(mean))


def _road_heading(scene: ScenarioBatch, index: int) -> float:
    """Heading of the original lane's centreline x = a + b y: along (dx, dy) = (b, 1)."""
    return math.atan2(1.0, float(scene.origin_line[index, 1]))


def neighbour_headings(pos: np.ndarray, mask: np.ndarray, fallback: float) -> np.ndarray:
    """Headings (M, K+1) of neighbours from their motion: positions (M, K+1, 2), mask (M, K+1).

    Central differences where both adjacent steps are present, one-sided at the ends of a
    track; ``fallback`` (the road's heading) where the car barely moves (a stopped car's
    heading would otherwise be noise) or has a single present step.
    """
    m, k1, _ = pos.shape
    nxt = np.zeros_like(pos)
    prv = np.zeros_like(pos)
    nxt[:, :-1] = pos[:, 1:]
    prv[:, 1:] = pos[:, :-1]
    has_next = np.zeros((m, k1), dtype=bool)
    has_prev = np.zeros((m, k1), dtype=bool)
    has_next[:, :-1] = mask[:, 1:] & mask[:, :-1]
    has_prev[:, 1:] = mask[:, 1:] & mask[:, :-1]
    ahead = np.where(has_next[..., None], nxt, pos)
    behind = np.where(has_prev[..., None], prv, pos)
    delta = ahead - behind
    steps = has_next.astype(float) + has_prev.astype(float)
    moving = np.linalg.norm(delta, axis=-1) > MIN_MOTION * np.maximum(steps, 1.0)
    heading = np.arctan2(delta[..., 1], delta[..., 0])
    return np.where(moving & (steps > 0), heading, fallback)


def car_corners(
    x: float, y: float, psi: float, length: float = CAR_LENGTH, width: float = CAR_WIDTH
) -> np.ndarray:
    """(4, 2) corners of a car centred at (x, y) with heading psi, in (x, y) order."""
    forward = np.array([math.cos(psi), math.sin(psi)])
    side = np.array([-math.sin(psi), math.cos(psi)])
    half_l, half_w = 0.5 * length * forward, 0.5 * width * side
    centre = np.array([x, y])
    return np.stack(
        [
            centre + half_l + half_w,
            centre + half_l - half_w,
            centre - half_l - half_w,
            centre - half_l + half_w,
        ]
    )


def _to_plot(xy: np.ndarray) -> np.ndarray:
    """Scenario (x, y) to plot (horizontal, vertical) = (y, x); the vertical axis is inverted."""
    return xy[..., ::-1]


@dataclass
class _Lanes:
    """The two centrelines and three boundaries of a scenario, each as (a, b) of x = a + b y."""

    centrelines: list[tuple[float, float]]
    boundaries: list[tuple[float, float]]
    width: float


def _lanes(scene: ScenarioBatch, index: int) -> _Lanes:
    """Centrelines, and boundaries at centreline +- w/2.

    The boundary between the two lanes is the midline of the centrelines: it is both
    centrelines +- w/2 when they are parallel (w is their mean distance) and avoids drawing
    two nearly coincident lines when they are not.
    """
    origin = tuple(float(v) for v in scene.origin_line[index])
    target = tuple(float(v) for v in scene.target_line[index])
    w = float(scene.lane_width[index])
    # Which side the target lies on, from the window's mean ego y; direction breaks a tie.
    y_mid = float(scene.ego_states[index, :, 1].mean())
    gap = (target[0] + target[1] * y_mid) - (origin[0] + origin[1] * y_mid)
    side = math.copysign(1.0, gap) if gap != 0 else float(scene.direction[index])
    middle = (0.5 * (origin[0] + target[0]), 0.5 * (origin[1] + target[1]))
    outer_origin = (origin[0] - side * w / 2, origin[1])
    outer_target = (target[0] + side * w / 2, target[1])
    return _Lanes([origin, target], [outer_origin, middle, outer_target], w)


def _line_x(line: tuple[float, float], y: np.ndarray) -> np.ndarray:
    return line[0] + line[1] * y


# --------------------------------------------------------------------------- drawing


@dataclass
class _Scene:
    """What one scenario's snapshots need, as numpy arrays, validated once."""

    human: np.ndarray  # (K+1, 3)
    plans: dict[str, np.ndarray]  # name -> (K+1, 3)
    plan_colours: dict[str, str]
    neighbour_pos: np.ndarray  # (M, K+1, 2)
    neighbour_mask: np.ndarray  # (M, K+1) bool
    neighbour_psi: np.ndarray  # (M, K+1)
    z: np.ndarray  # (M, K+1)
    unpredictable: int | None
    lanes: _Lanes
    lateral_limits: tuple[float, float]  # (top, bottom) of the inverted axis
    label: str


def _prepare(scene: ScenarioBatch, index: int, plans: Mapping[str, Tensor]) -> _Scene:
    _check_index(scene, index)
    _check_plans(plans, tuple(scene.ego_states.shape), only=index)
    _check_states(scene.ego_states, tuple(scene.ego_states.shape), "human", only=index)
    pos = scene.neighbour_pos[index].detach().cpu().double().numpy()
    mask = scene.neighbour_mask[index].detach().cpu().numpy().astype(bool)
    human = scene.ego_states[index].detach().cpu().double().numpy()
    plan_arrays = {k: v[index].detach().cpu().double().numpy() for k, v in plans.items()}
    lanes = _lanes(scene, index)
    return _Scene(
        human=human,
        plans=plan_arrays,
        plan_colours=model_colours(plans),
        neighbour_pos=pos,
        neighbour_mask=mask,
        neighbour_psi=neighbour_headings(pos, mask, _road_heading(scene, index)),
        z=scene.z[index].detach().cpu().double().numpy(),
        unpredictable=most_unpredictable_slot(scene, index),
        lanes=lanes,
        lateral_limits=_lateral_limits(human, plan_arrays, pos, mask, lanes),
        label=f"{scene.dataset[index]} {scene.period[index]}, scenario {index} "
        f"(ego {int(scene.ego_ids[index])})",
    )


def _lateral_limits(
    human: np.ndarray,
    plans: Mapping[str, np.ndarray],
    pos: np.ndarray,
    mask: np.ndarray,
    lanes: _Lanes,
) -> tuple[float, float]:
    """Vertical limits fixed over the whole scenario, so an animation does not jump.

    The road's two lanes over every window the ego sees, widened to show every car at every
    step, but never more than 1.5 lane widths beyond the road: a diverged plan or a neighbour
    leaving for a third lane should not shrink the road to a sliver.
    """
    w = lanes.width
    ys = np.array([human[:, 1].min() - WINDOW_BEHIND, human[:, 1].max() + WINDOW_AHEAD])
    road = np.concatenate([_line_x(b, ys) for b in lanes.boundaries])
    lo, hi = road.min(), road.max()
    cars = np.concatenate([human[:, 0], *(p[:, 0] for p in plans.values()), pos[..., 0][mask]])
    half = 0.5 * CAR_WIDTH + 0.3
    lo = max(min(lo, cars.min() - half), lo - 1.5 * w)
    hi = min(max(hi, cars.max() + half), hi + 1.5 * w)
    margin = 0.15 * w
    # Inverted: larger x (right of travel) at the bottom.
    return hi + margin, lo - margin


def _draw_car(ax: Axes, x: float, y: float, psi: float, colour: str, alpha: float, gid: str):
    patch = Polygon(
        _to_plot(car_corners(x, y, psi)),
        closed=True,
        facecolor=mcolors.to_rgba(colour, alpha),
        edgecolor=colour,
        linewidth=1.0,
        zorder=3,
        gid=gid,
    )
    ax.add_patch(patch)
    return patch


def history_alphas(num_segments: int, history_steps: int) -> np.ndarray:
    """(num_segments,) opacity of the last ``num_segments`` history segments, oldest first.

    The segment ending at the current step gets :data:`HISTORY_ALPHA`; each step further back
    loses ``HISTORY_ALPHA / history_steps``, so a segment's opacity says its age in steps.
    """
    age = np.arange(num_segments, 0, -1) - 1  # steps from each segment's end to now
    return HISTORY_ALPHA * (1.0 - age / history_steps)


def _draw_history(
    ax: Axes,
    xy: np.ndarray,
    present: np.ndarray,
    step: int,
    history_steps: int,
    colour: str,
    gid: str,
) -> LineCollection | None:
    """The path over steps step-history_steps..step as fading segments; xy (K+1, 2).

    Only segments whose two ends are present are drawn; None when there is none.
    """
    start = max(0, step - history_steps)
    if step - start < 1:
        return None
    pts = _to_plot(xy[start : step + 1])
    segments = np.stack([pts[:-1], pts[1:]], axis=1)  # (S, 2, 2)
    keep = present[start:step] & present[start + 1 : step + 1]
    alphas = history_alphas(len(segments), history_steps)
    if not keep.any():
        return None
    rgba = np.array([mcolors.to_rgba(colour, a) for a in alphas[keep]])
    lines = LineCollection(
        segments[keep],
        colors=rgba,
        linewidths=HISTORY_WIDTH,
        capstyle="butt",
        zorder=2,
        gid=gid,
    )
    ax.add_collection(lines)
    return lines


def _draw_lanes(ax: Axes, lanes: _Lanes, y_range: tuple[float, float]) -> list[Line2D]:
    """Centrelines dashed and boundaries solid, as straight lines over ``y_range``."""
    ys = np.asarray(y_range)
    styles = [(lanes.centrelines, "0.55", (0, (6, 6)), 0.9, "lane:centreline")]
    styles.append((lanes.boundaries, "0.25", "-", 1.1, "lane:boundary"))
    artists = []
    for lines, colour, style, width, gid in styles:
        for line in lines:
            (artist,) = ax.plot(
                ys,
                _line_x(line, ys),
                color=colour,
                linestyle=style,
                linewidth=width,
                zorder=1,
                gid=gid,
            )
            artists.append(artist)
    return artists


def _draw_cars(ax: Axes, s: _Scene, step: int, history_steps: int) -> list[Artist]:
    """Every car present at ``step`` with its fading history, and the z label; the artists."""
    artists: list[Artist | None] = []
    always = np.ones(s.human.shape[0], dtype=bool)
    for slot in range(s.neighbour_pos.shape[0]):
        colour = COLOURS["unpredictable" if slot == s.unpredictable else "neighbour"]
        name = NEIGHBOUR_SLOTS[slot]
        present = s.neighbour_mask[slot]
        artists.append(
            _draw_history(
                ax,
                s.neighbour_pos[slot],
                present,
                step,
                history_steps,
                colour,
                f"history:neighbour:{name}",
            )
        )
        if not present[step]:
            continue
        x, y = s.neighbour_pos[slot, step]
        psi = s.neighbour_psi[slot, step]
        artists.append(_draw_car(ax, x, y, psi, colour, 0.85, f"car:neighbour:{name}"))
        if slot == s.unpredictable:
            artists.append(
                ax.annotate(
                    f"z = {s.z[slot, step]:.2f} m",
                    (y, x),
                    xytext=(0, 9),
                    textcoords="offset points",
                    ha="center",
                    va="bottom",
                    fontsize=8,
                    color=colour,
                    zorder=5,
                    gid="label:z",
                )
            )
    for name, states in s.plans.items():
        colour = s.plan_colours[name]
        artists.append(
            _draw_history(ax, states[:, :2], always, step, history_steps, colour, f"history:{name}")
        )
        artists.append(_draw_car(ax, *states[step], colour, PLAN_ALPHA, f"car:{name}"))
    # The human last and nearly opaque: the translucent plans around it stay readable.
    human = COLOURS["human"]
    artists.append(
        _draw_history(ax, s.human[:, :2], always, step, history_steps, human, "history:human")
    )
    artists.append(_draw_car(ax, *s.human[step], human, 0.85, "car:human"))
    return [a for a in artists if a is not None]


def _decorate(ax: Axes, s: _Scene) -> None:
    """What stays the same over a scenario: road, limits, labels, legend."""
    ys = (s.human[:, 1].min() - WINDOW_BEHIND, s.human[:, 1].max() + WINDOW_AHEAD)
    _draw_lanes(ax, s.lanes, ys)
    ax.set_ylim(*s.lateral_limits)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("y, longitudinal (m); travel →")
    ax.set_ylabel("x, lateral (m)")
    ax.legend(
        handles=_legend_handles(s),
        loc="center left",
        bbox_to_anchor=(1.01, 0.5),
        fontsize=8,
        frameon=False,
    )


def _set_view(ax: Axes, s: _Scene, step: int, title: str | None) -> None:
    """The window that follows the human ego, and the time in the title."""
    centre = s.human[step, 1]
    ax.set_xlim(centre - WINDOW_BEHIND, centre + WINDOW_AHEAD)
    ax.set_title(f"{title or s.label}, t = {step * DT:.1f} s", fontsize=10)


def _legend_handles(s: _Scene) -> list[Patch]:
    handles = [Patch(color=COLOURS["human"], label="human")]
    handles += [Patch(color=c, alpha=0.8, label=name) for name, c in s.plan_colours.items()]
    handles.append(Patch(color=COLOURS["neighbour"], label="neighbour"))
    if s.unpredictable is not None:
        handles.append(Patch(color=COLOURS["unpredictable"], label="most unpredictable"))
    return handles


def _snapshot_figure(s: _Scene, dpi: int) -> tuple[Figure, Axes]:
    """A figure shaped for the scenario's aspect: 90 m of road over ~10 m of lanes is flat."""
    top, bottom = s.lateral_limits
    ratio = (top - bottom) / (WINDOW_BEHIND + WINDOW_AHEAD)
    height = min(max(SNAPSHOT_WIDTH_IN * 0.78 * ratio + 0.95, 1.5), 8.0)
    fig = Figure(figsize=(SNAPSHOT_WIDTH_IN, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def plot_snapshot(
    scene: ScenarioBatch,
    index: int,
    plans: Mapping[str, Tensor],
    step: int,
    *,
    history_steps: int = 20,
    ax: Axes | None = None,
    title: str | None = None,
) -> Figure:
    """Scenario ``index`` at step ``step`` (0..K), the paper's Figs. 1 and 4-7.

    Cars are 4.5 x 1.8 m rectangles: the human ego (blue) and each planned ego (its model's
    colour) at their states' headings, neighbours (gray; the one of
    :func:`most_unpredictable_slot` orange, labelled with its z at this step) at the heading
    of their motion; a neighbour absent at ``step`` is not drawn. Each car trails its path
    over the last ``history_steps`` steps, fading back in time. Lanes: centrelines dashed,
    boundaries solid. The view is 30 m behind to 60 m ahead of the human ego.

    plans: name -> (N, K+1, 3) planned states. Draws into ``ax`` when given (its figure is
    returned), else into a new figure.
    """
    if history_steps < 1:
        raise ConfigError(f"history_steps must be at least 1, got {history_steps}")
    _check_step(scene, step)
    s = _prepare(scene, index, plans)
    fig, ax = _snapshot_figure(s, SNAPSHOT_DPI) if ax is None else (ax.figure, ax)
    _decorate(ax, s)
    _draw_cars(ax, s, step, history_steps)
    _set_view(ax, s, step, title)
    return fig


# --------------------------------------------------------------------------- state bands

_STATE_LABELS = (("x", "lateral x (m)"), ("y", "longitudinal y (m)"), ("psi", "heading ψ (rad)"))


def _mean_std(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample std (ddof 1; 0 for one trajectory) over axis 0: (N, K+1, 3) -> (K+1, 3)."""
    mean = states.mean(axis=0)
    std = states.std(axis=0, ddof=1) if states.shape[0] > 1 else np.zeros_like(mean)
    return mean, std


def plot_state_bands(human: Tensor, plans: Mapping[str, Tensor], *, title: str = "") -> Figure:
    """The paper's Fig. 3: x, y and psi against time, mean line and mean +- 3 sigma band.

    human: (N, K+1, 3) human states; plans: name -> (N, K+1, 3) planned states of the same
    scenarios. The band is 3 sample standard deviations (ddof 1) across the N scenarios at
    each step, for the human (blue) and each model (its colour). The values are averaged as
    they are: mixing left and right lane changes averages their lateral moves away, so pass
    one direction (or mirror one) for a readable lateral panel.
    """
    if human.dim() != 3 or human.shape[-1] != 3 or human.shape[0] < 1 or human.shape[1] < 2:
        raise DataError(
            f"human states must be (N, K+1, 3) with N >= 1, K >= 1, got {tuple(human.shape)}",
            column="human",
        )
    _check_states(human, tuple(human.shape), "human")
    _check_plans(plans, tuple(human.shape))
    series = {"human": human, **plans}
    colours = {"human": COLOURS["human"], **model_colours(plans)}
    t = np.arange(human.shape[1]) * DT

    fig = Figure(figsize=(13.0, 3.8), dpi=SNAPSHOT_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3, sharex=True)
    for name, states in series.items():
        mean, std = _mean_std(states.detach().cpu().double().numpy())
        for i, ax in enumerate(axes):
            colour = colours[name]
            ax.fill_between(
                t,
                mean[:, i] - 3 * std[:, i],
                mean[:, i] + 3 * std[:, i],
                color=colour,
                alpha=0.18,
                linewidth=0,
                gid=f"band:{name}",
            )
            ax.plot(t, mean[:, i], color=colour, linewidth=1.8, label=name, gid=f"mean:{name}")
    for ax, (_, label) in zip(axes, _STATE_LABELS, strict=True):
        ax.set_xlabel("t (s)")
        ax.set_ylabel(label)
        ax.set_xlim(t[0], t[-1])
        ax.grid(alpha=0.3)
    n = human.shape[0]
    fig.suptitle(f"{title + ': ' if title else ''}mean ± 3σ over {n} trajectories", fontsize=11)
    axes[0].legend(fontsize=8, loc="best")
    return fig


# --------------------------------------------------------------------------- files


def _close(fig: Figure) -> None:
    """Release a figure: pyplot keeps its own figures alive until closed; ours are just freed."""
    pyplot = sys.modules.get("matplotlib.pyplot")
    if pyplot is not None:
        pyplot.close(fig)


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG at its own size and dpi, atomically; the figure is closed."""
    path = Path(path)
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format="png", dpi=fig.dpi)
    finally:
        _close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    log.info("wrote %s", path)
    return path


def animate_scenario(
    scene: ScenarioBatch,
    index: int,
    plans: Mapping[str, Tensor],
    path: str | Path,
    *,
    fps: int = 10,
    history_steps: int = 20,
) -> Path:
    """An animated GIF of :func:`plot_snapshot` over steps 0..K (one frame a step), at 80 dpi.

    At the default 10 fps the animation runs in real time (dt = 0.1 s). Written to a temporary
    file beside ``path`` and moved into place.
    """
    if fps < 1:
        raise ConfigError(f"fps must be at least 1, got {fps}")
    if history_steps < 1:
        raise ConfigError(f"history_steps must be at least 1, got {history_steps}")
    s = _prepare(scene, index, plans)
    fig, ax = _snapshot_figure(s, ANIMATION_DPI)
    _decorate(ax, s)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # PillowWriter picks the format from the suffix, so the temporary file ends in .gif.
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".gif", dir=path.parent)
    os.close(fd)
    writer = PillowWriter(fps=fps)
    try:
        with writer.saving(fig, tmp, ANIMATION_DPI):
            cars: list[Artist] = []
            for step in range(scene.horizon + 1):
                cars = _redraw_cars(fig, ax, s, step, history_steps, cars)
                writer.grab_frame()
        os.replace(tmp, path)
    finally:
        _close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    log.info("wrote %s (%d frames)", path, scene.horizon + 1)
    return path


def _redraw_cars(
    fig: Figure, ax: Axes, s: _Scene, step: int, history_steps: int, previous: list[Artist]
) -> list[Artist]:
    """Replace the cars of the previous frame (``previous``) by those of ``step``; the new ones.

    Only the cars move: the road, labels and legend stay, and the layout is solved on the
    first frame and then frozen (re-solving it every frame costs more than drawing).
    """
    for artist in previous:
        artist.remove()
    cars = _draw_cars(ax, s, step, history_steps)
    _set_view(ax, s, step, None)
    if step == 0:
        fig.draw_without_rendering()
        fig.set_layout_engine(None)
    return cars
