"""The zig-zag experiment's options, its run and its result.

:func:`run_zigzag` weaves one neighbour of one scenario (:mod:`.weave`), recomputes z on the
original and woven tracks, plans under every reward on both, and measures (:mod:`.measures`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import Tensor

from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.data.tracks import DT
from unpred.experiments.zigzag.choice import pick_scenario
from unpred.experiments.zigzag.measures import mean_z, min_distance
from unpred.experiments.zigzag.weave import weave_scene, weave_start_frame, weave_tracks
from unpred.planning.planner import PlannerConfig, plan
from unpred.predictor.lit import LitPredictor
from unpred.reward.linear import LinearReward
from unpred.unpredictability.measure import ZConfig, compute_z
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ZigzagConfig:
    """Options of the zig-zag experiment (``zigzag``).

    - amplitude_m: A, the lateral amplitude of the weave (m, >= 0; 0 leaves the car as it is)
    - period_s: T, its period (s, more than 2 dt = 0.2 s so that 10 Hz frames resolve it)
    - slot: the neighbour that weaves, one of ``NEIGHBOUR_SLOTS``
    - scenario: index in the given batch; None picks the first scenario whose ``slot`` is
      present at every step and has a full predictor history at the first z step
    - snapshot_step: step (0..K) of the figure; None = the step of the lane change

    From a config mapping: ``unpred.utils.options.build(ZigzagConfig, values, "zigzag")``;
    ``__post_init__`` checks the values, so a directly built instance is checked too.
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

    @property
    def slot_index(self) -> int:
        return NEIGHBOUR_SLOTS.index(self.slot)

    @property
    def ramp_frames(self) -> int:
        """Frames of the ramp-in: one period, rounded up."""
        return math.ceil(self.period_s / DT - 1e-9)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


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
    items = {k: v for k, v in (values or {}).items() if k != "_target_"}
    return build(PlannerConfig, items, "planner")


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
    smoothing_s: float | None = None,
) -> ZigzagResult:
    """Weave one neighbour of one scenario, recompute z, plan under every reward, measure.

    ``scenes`` is a split's batch, ``tracks`` the smoothed tracks table it was cut from,
    ``predictor`` the trained predictor z comes from (with ``zconfig``), ``rewards`` name ->
    learned reward (the pipeline's "baseline" and "unpredictability"). z of the original
    scenario is recomputed too, with the same predictor and options, so that both sides of the
    comparison come from one computation whatever ``scenes.z`` holds. ``smoothing_s`` is the
    tracks' smoothing width (``preprocess.smoothing_s``), which z's track-edge rule needs
    (:class:`unpred.unpredictability.measure.ZConfig`).
    """
    cfg = build(ZigzagConfig, config, "zigzag")
    if not rewards:
        raise ConfigError("run_zigzag needs at least one reward")
    planner = _planner_config(planner_config)
    z_cfg = build(ZConfig, zconfig, "predictor.z")
    slot = cfg.slot_index
    # Frames before the scenario start that z reads: the prediction's history, the track-edge
    # margin and, for the before-start window, the window itself.
    lead = z_cfg.n_steps + predictor.sampling.history_frames + z_cfg.edge_frames(smoothing_s)
    lead += z_cfg.window_frames or 0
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

    def z_of(tracks_table: pd.DataFrame, scene: ScenarioBatch) -> torch.Tensor:
        return compute_z(predictor, tracks_table, scene, z_cfg, smoothing_s=smoothing_s)[0]

    original = original.with_z(z_of(recorded, original))
    woven = weave_scene(original, 0, slot, woven_tracks)
    woven = woven.with_z(z_of(woven_tracks, woven))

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
