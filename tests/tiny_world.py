"""A small deterministic traffic world for the predictor and unpredictability tests.

Three straight lanes of 3.7 m (lane 1 leftmost, x growing to the right), cars at steady lane
speeds with a slow random speed drift and NGSIM-like position noise, recorded while they are
on a section of road, so tracks start and end at different frames. Three cars are special:
- ``lane_change_id`` moves from lane 2 to lane 3 with a quintic lateral profile over 4 s,
- ``weaving_id`` weaves inside lane 1 (a sinusoid of ``weave_amplitude_m``, ``weave_period_s``),
- ``constant_id`` drives in lane 2 at exactly constant speed in the lane centre.
The output is the canonical SMOOTHED tracks table (``unpred.data.tracks``): positions smoothed
with the symmetric exponential moving average of docs/method/data.md#smoothing-and-derivatives (T =
0.5 s), raw ones kept in ``x_raw``/``y_raw``, heading, speed and turn rate by forward differences
(the last frame of a track repeats the one before it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf

from unpred.data.scenarios import ScenarioBatch
from unpred.data.tracks import DT, TRACK_DTYPES

LANE_WIDTH = 3.7
LANE_SPEEDS = (15.0, 13.5, 12.0)  # m/s, lane 1 (left) fastest


@dataclass
class TinyWorld:
    tracks: pd.DataFrame
    weaving_id: int
    constant_id: int
    lane_change_id: int


def lane_centre(lane: int) -> float:
    return (lane - 0.5) * LANE_WIDTH


def symmetric_ema(values: np.ndarray, smoothing_s: float = 0.5) -> np.ndarray:
    """The smoothing of docs/method/data.md#smoothing-and-derivatives on one track ``(n,)``:
    the window shrinks symmetrically at the ends."""
    n = len(values)
    d = smoothing_s / DT
    i = np.arange(n)
    lag = np.abs(i[:, None] - i[None, :])
    reach = np.minimum(np.minimum(3 * d, i), n - 1 - i)[:, None]
    weight = np.where(lag <= reach, np.exp(-lag / d), 0.0)
    return weight @ values / weight.sum(axis=1)


def kinematics(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading, speed and turn rate ``(n,)`` by forward differences (last frame repeated)."""
    dx, dy = np.diff(x), np.diff(y)
    speed = np.hypot(dx, dy) / DT
    heading = np.arctan2(dy, dx)
    turn = np.angle(np.exp(1j * np.diff(heading))) / DT
    speed = np.append(speed, speed[-1])
    heading = np.append(heading, heading[-1])
    turn = np.append(turn, [0.0, 0.0])
    return heading, speed, turn


def _lane_of(x: np.ndarray) -> np.ndarray:
    return np.clip(np.floor(x / LANE_WIDTH).astype(np.int64) + 1, 1, len(LANE_SPEEDS))


def make_tiny_world(
    seed: int = 0,
    duration_s: float = 40.0,
    cars_per_lane: int = 12,
    spacing_m: float = 40.0,
    section_m: tuple[float, float] = (0.0, 500.0),
    noise_m: float = 0.05,
    weave_amplitude_m: float = 0.8,
    weave_period_s: float = 2.0,
    periods: tuple[str, ...] = ("t0",),
) -> TinyWorld:
    """The tiny world (see the module docstring); one table over all ``periods``."""
    rng = np.random.default_rng(seed)
    n_frames = round(duration_s / DT) + 1
    t = np.arange(n_frames) * DT
    tables = []
    for period in periods:
        cars = []  # (lane, y0, true x(t), true y(t))
        for li, v_lane in enumerate(LANE_SPEEDS):
            lane = li + 1
            for j in range(cars_per_lane):
                y0 = section_m[0] - 150.0 + j * spacing_m + 7.0 * li
                drift = np.cumsum(rng.normal(0.0, 0.02, n_frames))  # m/s random walk
                v = v_lane + rng.normal(0.0, 0.5) + np.clip(drift, -1.0, 1.0)
                y = y0 + np.concatenate([[0.0], np.cumsum(v[:-1]) * DT])
                x = lane_centre(lane) + 0.1 * np.sin(2 * np.pi * t / 7.0 + rng.uniform(0, 6))
                cars.append((x, y))
        # The special cars are appended last so their ids are the highest ones.
        lc_y0 = section_m[0] - 20.0
        u = np.clip((t - 15.0) / 4.0, 0.0, 1.0)
        lc_x = lane_centre(2) + LANE_WIDTH * (10 * u**3 - 15 * u**4 + 6 * u**5)
        cars.append((lc_x, lc_y0 + 13.0 * t))
        weave_x = lane_centre(1) + weave_amplitude_m * np.sin(2 * np.pi * t / weave_period_s)
        cars.append((weave_x, section_m[0] - 60.0 + 14.0 * t))
        cars.append((np.full(n_frames, lane_centre(2)), section_m[0] - 100.0 + 13.5 * t))
        for vid, (x, y) in enumerate(cars, start=1):
            on = (y >= section_m[0]) & (y <= section_m[1])
            if on.sum() < 10:
                continue
            frames = np.flatnonzero(on)
            xs, ys = x[frames], y[frames]
            x_raw = xs + rng.normal(0.0, noise_m, len(xs))
            y_raw = ys + rng.normal(0.0, noise_m, len(ys))
            x_s, y_s = symmetric_ema(x_raw), symmetric_ema(y_raw)
            heading, speed, turn = kinematics(x_s, y_s)
            tables.append(
                pd.DataFrame(
                    {
                        "dataset": "tiny",
                        "period": period,
                        "vehicle_id": vid,
                        "frame": frames,
                        "x": x_s,
                        "y": y_s,
                        "lane": _lane_of(xs),
                        "length": 4.5,
                        "width": 1.8,
                        "v_class": 2,
                        "x_raw": x_raw,
                        "y_raw": y_raw,
                        "heading": heading,
                        "speed": speed,
                        "turn_rate": turn,
                    }
                )
            )
    tracks = pd.concat(tables, ignore_index=True).astype(TRACK_DTYPES)
    n_cars = 3 * cars_per_lane + 3
    return TinyWorld(tracks, weaving_id=n_cars - 1, constant_id=n_cars, lane_change_id=n_cars - 2)


def scenes_from_tracks(
    tracks: pd.DataFrame,
    dataset: str,
    period: str,
    ego_ids: list[int],
    neighbour_ids: list[list[int]],
    start_frames: list[int],
    horizon: int = 70,
) -> ScenarioBatch:
    """A ScenarioBatch of windows ``start .. start + horizon`` read off ``tracks``.

    Ego states/actions and neighbour positions/speeds/masks come from the table; lane lines,
    widths and directions are placeholders (the predictor tests do not use them).
    """
    table = tracks[(tracks["dataset"] == dataset) & (tracks["period"] == period)]
    by_id = {int(v): g.set_index("frame") for v, g in table.groupby("vehicle_id")}
    n, m, k1 = len(ego_ids), len(neighbour_ids[0]), horizon + 1
    ego_states = torch.zeros(n, k1, 3, dtype=torch.float64)
    ego_actions = torch.zeros(n, horizon, 2, dtype=torch.float64)
    pos = torch.zeros(n, m, k1, 2, dtype=torch.float64)
    speed = torch.zeros(n, m, k1, dtype=torch.float64)
    mask = torch.zeros(n, m, k1, dtype=torch.bool)
    offset = torch.zeros(n, 2, dtype=torch.float64)
    for i, (ego, start) in enumerate(zip(ego_ids, start_frames, strict=True)):
        frames = np.arange(start, start + k1)
        e = by_id[ego].reindex(frames)
        offset[i] = torch.tensor([e["x"].iloc[0], e["y"].iloc[0]])
        ego_states[i] = torch.tensor(e[["x", "y", "heading"]].to_numpy()) - torch.cat(
            [offset[i], torch.zeros(1, dtype=torch.float64)]
        )
        ego_actions[i] = torch.tensor(e[["speed", "turn_rate"]].to_numpy()[:-1])
        for j, nid in enumerate(neighbour_ids[i]):
            if nid < 0 or nid not in by_id:
                continue
            g = by_id[nid].reindex(frames)
            ok = g["x"].notna().to_numpy().copy()
            mask[i, j] = torch.from_numpy(ok)
            xy = np.nan_to_num(g[["x", "y"]].to_numpy()) - offset[i].numpy()
            pos[i, j] = torch.from_numpy(np.where(ok[:, None], xy, 0.0))
            speed[i, j] = torch.from_numpy(np.nan_to_num(g["speed"].to_numpy()))
    zeros_n = torch.zeros(n, dtype=torch.float64)
    return ScenarioBatch(
        ego_states=ego_states,
        ego_actions=ego_actions,
        neighbour_pos=pos,
        neighbour_speed=speed,
        neighbour_mask=mask,
        neighbour_ids=torch.tensor(neighbour_ids, dtype=torch.int64),
        target_line=torch.zeros(n, 2, dtype=torch.float64),
        origin_line=torch.zeros(n, 2, dtype=torch.float64),
        lane_width=zeros_n + LANE_WIDTH,
        desired_speed=zeros_n,
        ego_ids=torch.tensor(ego_ids, dtype=torch.int64),
        start_frame=torch.tensor(start_frames, dtype=torch.int64),
        lc_frame=torch.tensor(start_frames, dtype=torch.int64) + 20,
        direction=torch.ones(n, dtype=torch.int64),
        offset=offset,
        z=torch.zeros(n, m, k1, dtype=torch.float64),
        dataset=[dataset] * n,
        period=[period] * n,
    )


CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


def tiny_config(**predictor_overrides: Any) -> DictConfig:
    """The real predictor and trainer config groups with a test-sized budget.

    ``predictor_overrides`` are dotted keys under ``predictor`` (``{"training.lr": 1e-4}``).
    """
    cfg = OmegaConf.create(
        {
            "seed": 0,
            "predictor": OmegaConf.load(CONF_DIR / "predictor" / "cslstm.yaml"),
            "trainer": OmegaConf.load(CONF_DIR / "trainer" / "default.yaml"),
        }
    )
    small = {
        "data.stride_frames": 5,
        "data.max_train_samples": 1000,
        "data.max_val_samples": 200,
        "data.max_test_samples": 300,
        "training.pretrain_epochs": 1,
        "training.train_epochs": 1,
    }
    for key, value in {**small, **predictor_overrides}.items():
        OmegaConf.update(cfg, f"predictor.{key}", value)
    cfg.trainer.enable_progress_bar = False
    cfg.trainer.log_every_n_steps = 5
    return cfg
