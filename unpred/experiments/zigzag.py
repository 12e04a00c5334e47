"""The artificial zig-zag experiment (paper Fig. 1): make one neighbour weave, then re-plan.

Take one lane-change scenario, make one of its neighbours weave sideways, recompute that
neighbour's unpredictability z with the predictor on the woven tracks, plan the lane change
under every reward on the original and on the woven scenario, and compare how close each
planned ego comes to the weaving car.

Notation: one scenario of K action steps, states x_0..x_K at frames f_0..f_0 + K
(f_0 = ``start_frame``); n = t_n / dt look-back steps of z (2), H = frames of the predictor's
history (30 for 3 s at 10 Hz); A = amplitude (m), T = period (s), dt = 0.1 s.

The weave, on the woven vehicle's rows at frames f >= f_w, with t = (f - f_w) dt:

    x(f) += A r(t / T) sin(2 pi t / T),   r(u) = 10 u^3 - 15 u^4 + 6 u^5 on [0, 1], 1 after,

a quintic smoothstep ramp-in over the first period: the offset and its first two time
derivatives are 0 at f_w and continuous at f_w + T/dt, so the woven car's position, heading and
turn rate do not jump. The first z step k = 0 predicts from frame f_0 - n with a history back
to f_0 - n - H; the weave starts one ramp earlier, f_w = f_0 - n - H - ceil(T / dt), so every
history the predictor sees in the scenario is woven at full amplitude.

What the woven tracks table changes (``weave_tracks``), on that one vehicle only:
- ``x`` (the smoothed lateral position) gets the offset, and so does ``x_raw`` when present, so
  that the measurement noise (``x_raw - x``) is the recorded one;
- ``heading``, ``speed`` and ``turn_rate``, when present, are recomputed from the woven
  positions by :func:`unpred.data.smoothing.kinematics`, the definition of the tracks table
  (the unicycle rolled from the first frame reproduces the positions);
- ``y`` and the ``lane`` label stay as recorded: a weave of A below half a lane width keeps
  the car's centre in its lane, where the label is right; ``run_zigzag`` warns of a larger one.

The woven scenario (``weave_scene``) replays the woven positions and speeds of that neighbour
slot; everything else, the desired speed v_d included, is the original scenario's, so the
neighbour's path is the only difference between the two plans of a reward.

Distances are centre to centre, |p_k(ego) - p_k(neighbour)|, minimised over the steps
k = 1..K where the neighbour is present.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from matplotlib.image import imread
from torch import Tensor

from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.data.smoothing import kinematics
from unpred.data.tracks import DT
from unpred.evaluation.plots import plot_snapshot, save_figure
from unpred.pipeline.models import AWARE, BASELINE
from unpred.pipeline.stages import FittedReward, ScenarioSets
from unpred.planning.planner import PlannerConfig, plan
from unpred.predictor.checkpoint import load_predictor
from unpred.predictor.lit import LitPredictor
from unpred.reward.linear import LinearReward
from unpred.unpredictability.measure import ZConfig, compute_z
from unpred.utils.artefacts import atomic_write_text
from unpred.utils.devices import known_keys
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

_KINEMATIC_COLUMNS = ("heading", "speed", "turn_rate")
JSON_NAME = "zigzag.json"
MARKDOWN_NAME = "zigzag.md"
FIGURE_NAME = "zigzag.png"


# --------------------------------------------------------------------------- config


@dataclass(frozen=True)
class ZigzagConfig:
    """Options of the zig-zag experiment (``zigzag``).

    - amplitude_m: A, the lateral amplitude of the weave (m, >= 0; 0 leaves the car as it is)
    - period_s: T, its period (s, more than 2 dt = 0.2 s so that 10 Hz frames resolve it)
    - slot: the neighbour that weaves, one of ``NEIGHBOUR_SLOTS``
    - scenario: index in the given batch; None picks the first scenario whose ``slot`` is
      present at every step and has a full predictor history at the first z step
    - snapshot_step: step (0..K) of the figure; None = the step of the lane change
    """

    amplitude_m: float = 1.0
    period_s: float = 3.0
    slot: str = "target_preceding"
    scenario: int | None = None
    snapshot_step: int | None = None

    def __post_init__(self) -> None:
        for name in ("amplitude_m", "period_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"zigzag.{name}={value!r}: must be a number")
            if not math.isfinite(value):
                raise ConfigError(f"zigzag.{name}={value!r}: must be finite")
        if self.amplitude_m < 0:
            raise ConfigError(f"zigzag.amplitude_m={self.amplitude_m}: must be >= 0")
        if not self.period_s > 2 * DT:
            raise ConfigError(
                f"zigzag.period_s={self.period_s}: must exceed 2 dt = {2 * DT:g} s "
                "(a shorter weave aliases at 10 Hz)"
            )
        if self.slot not in NEIGHBOUR_SLOTS:
            raise ConfigError(f"zigzag.slot={self.slot!r}; expected one of {NEIGHBOUR_SLOTS}")
        for name in ("scenario", "snapshot_step"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"zigzag.{name}={value!r}: must be null or an integer >= 0")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | ZigzagConfig | None) -> ZigzagConfig:
        if isinstance(values, ZigzagConfig):
            return values
        return cls(**known_keys(cls, values or {}, "zigzag"))

    @property
    def slot_index(self) -> int:
        return NEIGHBOUR_SLOTS.index(self.slot)

    @property
    def ramp_frames(self) -> int:
        """Frames of the ramp-in: one period, rounded up."""
        return math.ceil(self.period_s / DT - 1e-9)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --------------------------------------------------------------------------- the weave


def weave_offset(
    frames: np.ndarray, from_frame: int, amplitude_m: float, period_s: float
) -> np.ndarray:
    """Lateral offset (n,) in m at ``frames (n,)``: 0 before ``from_frame``, then ramped sine."""
    t = (np.asarray(frames, dtype=np.float64) - from_frame) * DT
    u = np.clip(t / period_s, 0.0, 1.0)
    ramp = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    return np.where(t >= 0, amplitude_m * ramp * np.sin(2 * np.pi * t / period_s), 0.0)


def weave_start_frame(start_frame: int, lead_frames: int, period_s: float) -> int:
    """f_w = f_0 - lead - ceil(T / dt): the weave is at full amplitude from f_0 - lead on.

    ``lead_frames`` is how far before the scenario's first frame the first z step's history
    reaches (n + H, see the module docstring).
    """
    return int(start_frame) - int(lead_frames) - math.ceil(period_s / DT - 1e-9)


def _vehicle_rows(tracks: pd.DataFrame, dataset: str, period: str, vehicle_id: int) -> np.ndarray:
    """Positions (n,) of the vehicle's rows in ``tracks``, in frame order."""
    match = (
        (tracks["dataset"].astype(str).to_numpy() == str(dataset))
        & (tracks["period"].astype(str).to_numpy() == str(period))
        & (tracks["vehicle_id"].to_numpy() == int(vehicle_id))
    )
    rows = np.flatnonzero(match)
    if rows.size == 0:
        raise DataError(
            f"vehicle {vehicle_id} of {dataset} {period} is not in the tracks table",
            column="vehicle_id",
        )
    return rows[np.argsort(tracks["frame"].to_numpy()[rows], kind="stable")]


def weave_tracks(
    tracks: pd.DataFrame,
    dataset: str,
    period: str,
    vehicle_id: int,
    amplitude_m: float,
    period_s: float,
    from_frame: int,
) -> pd.DataFrame:
    """A copy of ``tracks`` in which one vehicle weaves from ``from_frame`` on (module docstring).

    Only that vehicle's ``x`` (and ``x_raw``) and, where the table has them, its ``heading``,
    ``speed`` and ``turn_rate`` change. Raises :class:`DataError` if the vehicle is absent or
    its frames are not consecutive.
    """
    rows = _vehicle_rows(tracks, dataset, period, vehicle_id)
    frames = tracks["frame"].to_numpy(dtype=np.int64)[rows]
    if np.any(np.diff(frames) != 1):
        raise DataError(
            f"frames of vehicle {vehicle_id} of {dataset} {period} are not consecutive",
            column="frame",
        )
    offset = weave_offset(frames, from_frame, amplitude_m, period_s)
    out = tracks.copy()
    column = out.columns.get_loc
    x = tracks["x"].to_numpy(dtype=np.float64)[rows] + offset
    y = tracks["y"].to_numpy(dtype=np.float64)[rows]
    out.iloc[rows, column("x")] = x
    if "x_raw" in out.columns:
        out.iloc[rows, column("x_raw")] = tracks["x_raw"].to_numpy(np.float64)[rows] + offset
    derived = dict(zip(_KINEMATIC_COLUMNS, kinematics(x, y, DT), strict=True))
    for name, values in derived.items():
        if name in out.columns:
            out.iloc[rows, column(name)] = values
    return out


def _slot_index(slot: str | int) -> int:
    if isinstance(slot, str):
        if slot not in NEIGHBOUR_SLOTS:
            raise ConfigError(f"slot {slot!r}; expected one of {NEIGHBOUR_SLOTS}")
        return NEIGHBOUR_SLOTS.index(slot)
    if not 0 <= int(slot) < len(NEIGHBOUR_SLOTS):
        raise ConfigError(f"slot {slot} is outside 0..{len(NEIGHBOUR_SLOTS) - 1}")
    return int(slot)


def weave_scene(
    scene: ScenarioBatch, index: int, slot: str | int, woven_tracks: pd.DataFrame
) -> ScenarioBatch:
    """Scenario ``index`` of ``scene`` (a batch of 1) with neighbour ``slot`` replayed from
    ``woven_tracks``.

    The slot's positions (minus the scenario's ``offset``) and speeds at steps 0..K are read off
    ``woven_tracks`` where the slot is present (masked steps stay 0, as at extraction); every
    other field, z included, is the original's (recompute z with
    :func:`unpred.unpredictability.measure.compute_z`).
    Raises :class:`DataError` if the woven tracks
    lack the vehicle at a present step.
    """
    if not 0 <= index < scene.num_scenarios:
        raise ConfigError(f"scenario index {index} is outside 0..{scene.num_scenarios - 1}")
    m = _slot_index(slot)
    one = scene.select([index])
    vehicle_id = int(one.neighbour_ids[0, m])
    if vehicle_id < 0:
        raise DataError(f"scenario {index} has no {NEIGHBOUR_SLOTS[m]} neighbour", column="slot")
    missing_columns = [c for c in ("x", "y", "speed") if c not in woven_tracks.columns]
    if missing_columns:
        raise DataError(f"woven tracks lack column(s) {missing_columns}", column=missing_columns[0])
    rows = _vehicle_rows(woven_tracks, one.dataset[0], one.period[0], vehicle_id)
    track = woven_tracks.iloc[rows].set_index("frame")
    frames = int(one.start_frame[0]) + np.arange(one.horizon + 1)
    present = one.neighbour_mask[0, m].cpu().numpy()
    missing = present & ~np.isin(frames, track.index.to_numpy())
    if missing.any():
        raise DataError(
            f"woven tracks lack vehicle {vehicle_id} at frame {frames[missing][0]}, "
            f"where scenario {index} replays it",
            column="frame",
        )
    window = track.reindex(frames)
    xy = window[["x", "y"]].to_numpy(dtype=np.float64) - one.offset[0].cpu().numpy()
    xy = np.where(present[:, None], xy, 0.0)
    speed = np.where(present, window["speed"].to_numpy(dtype=np.float64), 0.0)
    pos = one.neighbour_pos.clone()
    speeds = one.neighbour_speed.clone()
    pos[0, m] = torch.from_numpy(xy).to(pos)
    speeds[0, m] = torch.from_numpy(speed).to(speeds)
    return replace(one, neighbour_pos=pos, neighbour_speed=speeds)


# --------------------------------------------------------------------------- measures


def min_distance(ego_states: Tensor, neighbour_pos: Tensor, mask: Tensor) -> Tensor:
    """(N,) smallest centre distance over steps 1..K where the neighbour is present (nan: never).

    ego_states (N, K+1, 3) or (N, K+1, 2), neighbour_pos (N, K+1, 2), mask (N, K+1) bool.
    """
    gap = torch.linalg.vector_norm(ego_states[:, 1:, :2] - neighbour_pos[:, 1:], dim=-1)
    gap = torch.where(mask[:, 1:].bool(), gap, torch.inf)
    nearest = gap.amin(dim=1)
    return torch.where(torch.isinf(nearest), torch.nan, nearest)


def mean_z(scene: ScenarioBatch, slot: int) -> float:
    """Mean z of neighbour ``slot`` of a one-scenario batch over the steps it is present."""
    present = scene.neighbour_mask[0, slot]
    if not present.any():
        return math.nan
    return float(scene.z[0, slot][present].double().mean())


# --------------------------------------------------------------------------- the experiment


def _first_frames(tracks: pd.DataFrame) -> dict[tuple[str, str, int], int]:
    """First frame of every (dataset, period, vehicle_id) of ``tracks``."""
    first = tracks.groupby(["dataset", "period", "vehicle_id"], sort=False)["frame"].min()
    return {(str(d), str(p), int(v)): int(f) for (d, p, v), f in first.items()}


def _ineligible_reason(
    scenes: ScenarioBatch, i: int, slot: int, lead_frames: int, first: dict
) -> str | None:
    """Why scenario ``i`` cannot weave ``slot`` (None when it can)."""
    vehicle_id = int(scenes.neighbour_ids[i, slot])
    if vehicle_id < 0:
        return f"has no {NEIGHBOUR_SLOTS[slot]} neighbour"
    masked = int((~scenes.neighbour_mask[i, slot].bool()).sum())
    if masked:
        return f"misses its {NEIGHBOUR_SLOTS[slot]} neighbour at {masked} steps"
    needed = int(scenes.start_frame[i]) - lead_frames
    seen = first.get((str(scenes.dataset[i]), str(scenes.period[i]), vehicle_id))
    if seen is None:
        return f"has {NEIGHBOUR_SLOTS[slot]} vehicle {vehicle_id}, absent from the tracks table"
    if seen > needed:
        return (
            f"has {NEIGHBOUR_SLOTS[slot]} vehicle {vehicle_id} first seen at frame {seen}, "
            f"after frame {needed} where the first z step's history starts"
        )
    return None


def pick_scenario(
    scenes: ScenarioBatch,
    tracks: pd.DataFrame,
    slot: int,
    lead_frames: int,
    scenario: int | None = None,
) -> int:
    """The scenario to weave: ``scenario`` after checking it, else the eligible one whose
    neighbour comes closest to the human ego (where a weave can matter to the lane change).

    Eligible: neighbour ``slot`` present at every step 0..K and tracked from
    ``start_frame - lead_frames`` on (a full predictor history at the first z step). Raises
    :class:`ConfigError` for an index outside the batch, :class:`DataError` when the asked
    scenario, or every scenario, is not eligible.
    """
    n = scenes.num_scenarios
    first = _first_frames(tracks)
    if scenario is not None:
        if not 0 <= scenario < n:
            raise ConfigError(f"zigzag.scenario={scenario} is outside 0..{n - 1}")
        reason = _ineligible_reason(scenes, scenario, slot, lead_frames, first)
        if reason is not None:
            raise DataError(f"zigzag.scenario={scenario} {reason}", column="zigzag.scenario")
        return scenario
    eligible = [
        i for i in range(n) if _ineligible_reason(scenes, i, slot, lead_frames, first) is None
    ]
    if eligible:
        rows = torch.tensor(eligible)
        closest = min_distance(
            scenes.ego_states[rows],
            scenes.neighbour_pos[rows, slot],
            scenes.neighbour_mask[rows, slot],
        )
        return eligible[int(torch.argmin(closest))]
    raise DataError(
        f"none of the {n} scenarios has a {NEIGHBOUR_SLOTS[slot]} neighbour present at every "
        "step with a full history at the first z step; choose another zigzag.slot",
        column="zigzag.slot",
    )


@dataclass
class ZigzagResult:
    """What the experiment measured, and what its figure draws.

    - config: the options used; scenario: index in the given batch; slot: neighbour slot name;
      vehicle_id: the weaving car; from_frame: f_w; snapshot_step: step of the figure
    - z_mean: {"original", "woven"} mean z of the weaving neighbour over the window
    - z_mean_by_slot: slot name -> {"original", "woven"} for every present slot
    - min_distance: reward name -> {"original", "woven"} nearest centre distance (m) of the
      planned ego to the weaving car over steps 1..K
    - human_min_distance: {"original", "woven"} the same for the recorded ego
    - converged: reward name -> {"original", "woven"} whether the planner converged
    - original_scene, woven_scene: one-scenario batches with their z
    - plans_original, plans_woven: reward name -> planned states (1, K+1, 3)
    """

    config: ZigzagConfig
    scenario: int
    slot: str
    vehicle_id: int
    from_frame: int
    snapshot_step: int
    z_mean: dict[str, float]
    z_mean_by_slot: dict[str, dict[str, float]]
    min_distance: dict[str, dict[str, float]]
    human_min_distance: dict[str, float]
    converged: dict[str, dict[str, bool]]
    original_scene: ScenarioBatch
    woven_scene: ScenarioBatch
    plans_original: dict[str, Tensor]
    plans_woven: dict[str, Tensor]

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe summary: numbers, names and the config (nan becomes None)."""
        scene = self.woven_scene
        return _json_safe(
            {
                "config": self.config.to_dict(),
                "dataset": scene.dataset[0],
                "period": scene.period[0],
                "split": scene.split,
                "scenario": self.scenario,
                "ego_id": int(scene.ego_ids[0]),
                "slot": self.slot,
                "vehicle_id": self.vehicle_id,
                "from_frame": self.from_frame,
                "start_frame": int(scene.start_frame[0]),
                "snapshot_step": self.snapshot_step,
                "z_mean": self.z_mean,
                "z_mean_by_slot": self.z_mean_by_slot,
                "min_distance": {
                    name: {**d, "change": d["woven"] - d["original"]}
                    for name, d in self.min_distance.items()
                },
                "human_min_distance": self.human_min_distance,
                "converged": self.converged,
            }
        )


def _json_safe(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


def _planner_config(values: PlannerConfig | Mapping[str, Any] | None) -> PlannerConfig:
    """A PlannerConfig from itself or the ``planner`` config section (``_target_`` ignored)."""
    if isinstance(values, PlannerConfig):
        return values
    return PlannerConfig.from_mapping(values)


def _period_tracks(tracks: pd.DataFrame, dataset: str, period: str) -> pd.DataFrame:
    """The rows of one (dataset, period): z and the weave never look across periods."""
    keep = (tracks["dataset"].astype(str) == str(dataset)) & (
        tracks["period"].astype(str) == str(period)
    )
    return tracks.loc[keep]


def run_zigzag(
    scenes: ScenarioBatch,
    tracks: pd.DataFrame,
    predictor: LitPredictor,
    zconfig: Mapping[str, Any] | ZConfig | None,
    rewards: Mapping[str, LinearReward],
    planner_config: PlannerConfig | Mapping[str, Any] | None,
    config: Mapping[str, Any] | ZigzagConfig | None = None,
) -> ZigzagResult:
    """Weave one neighbour of one scenario, recompute z, plan under every reward, measure.

    ``scenes`` is a split's batch, ``tracks`` the smoothed tracks table it was cut from,
    ``predictor`` the trained predictor z comes from (with ``zconfig``), ``rewards`` name ->
    learned reward (the pipeline's "baseline" and "unpredictability"). z of the original
    scenario is recomputed too, with the same predictor and options, so that both sides of the
    comparison come from one computation whatever ``scenes.z`` holds.
    """
    cfg = ZigzagConfig.from_dict(config)
    if not rewards:
        raise ConfigError("run_zigzag needs at least one reward")
    planner = _planner_config(planner_config)
    z_cfg = ZConfig.from_dict(zconfig)
    slot = cfg.slot_index
    lead = z_cfg.n_steps + predictor.sampling.history_frames
    index = pick_scenario(scenes, tracks, slot, lead, cfg.scenario)
    original = scenes.select([index])
    step = _snapshot_step(original, cfg.snapshot_step)
    dataset, period = original.dataset[0], original.period[0]
    vehicle_id = int(original.neighbour_ids[0, slot])
    from_frame = weave_start_frame(int(original.start_frame[0]), lead, cfg.period_s)
    if cfg.amplitude_m > float(original.lane_width[0]) / 2:
        log.warning(
            "a weave of %g m takes the centre of vehicle %d across a line of its %.2f m lane; "
            "its lane label is kept as recorded",
            cfg.amplitude_m,
            vehicle_id,
            float(original.lane_width[0]),
        )
    log.info(
        "zig-zag: scenario %d (%s %s, ego %d), %s vehicle %d weaves A = %g m, T = %g s "
        "from frame %d",
        index,
        dataset,
        period,
        int(original.ego_ids[0]),
        cfg.slot,
        vehicle_id,
        cfg.amplitude_m,
        cfg.period_s,
        from_frame,
    )

    recorded = _period_tracks(tracks, dataset, period)
    woven_tracks = weave_tracks(
        recorded, dataset, period, vehicle_id, cfg.amplitude_m, cfg.period_s, from_frame
    )
    original = original.with_z(compute_z(predictor, recorded, original, z_cfg)[0])
    woven = weave_scene(original, 0, slot, woven_tracks)
    woven = woven.with_z(compute_z(predictor, woven_tracks, woven, z_cfg)[0])

    both = ScenarioBatch.concat([original, woven])
    plans_original, plans_woven, distances, converged = {}, {}, {}, {}
    for name, reward in rewards.items():
        planned = plan(both, reward, planner)
        plans_original[name], plans_woven[name] = planned.states[:1], planned.states[1:]
        distances[name] = _distances(both, planned.states, slot)
        converged[name] = dict(zip(("original", "woven"), planned.converged.tolist(), strict=True))

    result = ZigzagResult(
        config=cfg,
        scenario=index,
        slot=cfg.slot,
        vehicle_id=vehicle_id,
        from_frame=from_frame,
        snapshot_step=step,
        z_mean={"original": mean_z(original, slot), "woven": mean_z(woven, slot)},
        z_mean_by_slot={
            NEIGHBOUR_SLOTS[m]: {"original": mean_z(original, m), "woven": mean_z(woven, m)}
            for m in range(len(NEIGHBOUR_SLOTS))
            if original.neighbour_mask[0, m].any()
        },
        min_distance=distances,
        human_min_distance=_distances(both, both.ego_states, slot),
        converged=converged,
        original_scene=original,
        woven_scene=woven,
        plans_original=plans_original,
        plans_woven=plans_woven,
    )
    log.info(
        "zig-zag: mean z %.3f -> %.3f m; min distance %s",
        result.z_mean["original"],
        result.z_mean["woven"],
        ", ".join(
            f"{name} {d['original']:.2f} -> {d['woven']:.2f} m" for name, d in distances.items()
        ),
    )
    return result


def _snapshot_step(scene: ScenarioBatch, step: int | None) -> int:
    """The figure's step: ``step`` after checking it, else the lane change's (in 0..K)."""
    k = scene.horizon
    if step is None:
        return min(max(int(scene.lc_frame[0] - scene.start_frame[0]), 0), k)
    if step > k:
        raise ConfigError(f"zigzag.snapshot_step={step} is outside 0..{k} (K = {k})")
    return step


def _distances(both: ScenarioBatch, states: Tensor, slot: int) -> dict[str, float]:
    """{"original", "woven"} min distances of ``states (2, K+1, 3)`` to the slot's car."""
    nearest = min_distance(
        states.to(torch.float64),
        both.neighbour_pos[:, slot].to(torch.float64),
        both.neighbour_mask[:, slot],
    )
    return {"original": float(nearest[0]), "woven": float(nearest[1])}


# --------------------------------------------------------------------------- output


def format_zigzag_markdown(result: ZigzagResult) -> str:
    """A short description and the table: reward, min distance original, woven, change."""
    d = result.to_dict()
    cfg = result.config
    lines = [
        "### Zig-zag experiment: minimum distance to the weaving car (m)",
        "",
        f"{d['dataset']} {d['period']}, scenario {d['scenario']} (ego {d['ego_id']}): the "
        f"{result.slot} neighbour (vehicle {result.vehicle_id}) weaves with amplitude "
        f"{cfg.amplitude_m:g} m and period {cfg.period_s:g} s. Its mean z over the window: "
        f"{_cell(result.z_mean['original'], 3)} m recorded, "
        f"{_cell(result.z_mean['woven'], 3)} m woven.",
        "",
        "| reward | min distance original | min distance woven | change |",
        "|:---|---:|---:|---:|",
    ]
    rows = [("human (recorded)", result.human_min_distance)] + list(result.min_distance.items())
    for name, dist in rows:
        change = dist["woven"] - dist["original"]
        cells = [name, _cell(dist["original"]), _cell(dist["woven"]), _cell(change, signed=True)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Distances are centre to centre over steps 1..K; the human row is the recorded ego, "
        "which does not react to the weave.",
        "",
    ]
    return "\n".join(lines)


def _cell(value: float, digits: int = 2, signed: bool = False) -> str:
    if not math.isfinite(value):
        return "n/a"
    return f"{value:+.{digits}f}" if signed else f"{value:.{digits}f}"


def zigzag_title(result: ZigzagResult) -> str:
    cfg = result.config
    return (
        f"zig-zag: {result.slot} weaves (A = {cfg.amplitude_m:g} m, T = {cfg.period_s:g} s), "
        f"mean z {_cell(result.z_mean['original'])} -> {_cell(result.z_mean['woven'])} m"
    )


def write_zigzag(
    result: ZigzagResult, results_dir: str | Path, figures_dir: str | Path
) -> list[Path]:
    """``results_dir``/zigzag.json and zigzag.md, ``figures_dir``/zigzag.png; all atomic.

    The figure is :func:`unpred.evaluation.plots.plot_snapshot` of the woven scenario at the
    snapshot step with every reward's plan on it. Returns the three paths.
    """

    results_dir, figures_dir = Path(results_dir), Path(figures_dir)
    json_path = results_dir / JSON_NAME
    markdown_path = results_dir / MARKDOWN_NAME
    atomic_write_text(json_path, json.dumps(result.to_dict(), indent=2, allow_nan=False) + "\n")
    atomic_write_text(markdown_path, format_zigzag_markdown(result))
    fig = plot_snapshot(
        result.woven_scene,
        0,
        result.plans_woven,
        result.snapshot_step,
        title=zigzag_title(result),
    )
    figure_path = save_figure(fig, figures_dir / FIGURE_NAME)
    log.info("zig-zag results in %s, %s; figure %s", json_path, markdown_path, figure_path)
    return [json_path, markdown_path, figure_path]


def zigzag_report(
    zcfg: dict[str, Any],
    cfg: dict[str, Any],
    scenes: ScenarioSets,
    tracks,
    checkpoint: Path,
    rewards: dict[str, FittedReward],
    run_dir: Path,
    writer=None,
) -> dict[str, float]:
    """The artificial zig-zag experiment (paper Fig. 1) on one scenario of ``zcfg['split']``:
    results/zigzag.{json,md}, figures/zigzag.png; minimum distances and z as metrics."""
    options = {k: v for k, v in zcfg.items() if k not in ("enabled", "split")}
    drawn = {m: rewards[m].reward for m in (BASELINE, AWARE)}
    result = run_zigzag(
        scenes[zcfg["split"]],
        tracks,
        load_predictor(checkpoint),
        cfg["predictor"]["z"],
        drawn,
        cfg["planner"],
        options,
    )
    paths = write_zigzag(result, run_dir / "results", run_dir / "figures")
    log.info("zig-zag experiment: %s", ", ".join(str(p) for p in paths))
    numbers = result.to_dict()
    metrics = {}
    for model, distance in numbers["min_distance"].items():
        for side in ("original", "woven"):
            metrics[f"zigzag/min_distance/{model}/{side}"] = distance[side]
    metrics["zigzag/z_mean/original"] = numbers["z_mean"]["original"]
    metrics["zigzag/z_mean/woven"] = numbers["z_mean"]["woven"]
    if writer is not None:
        # write_zigzag returns [json, markdown, png]: the figure goes to TensorBoard as well.
        writer.add_image("zigzag", imread(paths[-1])[..., :3], 0, dataformats="HWC")
    return {k: float(v) for k, v in metrics.items() if v is not None}
