"""Benchmark: smoothing, lane-change detection and scenario extraction on a big tracks table.

The table is made here by a simple vectorised generator (it is not the synthetic world of
docs/method/synthetic_world.md, only traffic of the right size and shape): three 15-minute periods
on a straight 5-lane road (3.7 m lanes), vehicles entering at y = 0 at random frames with a constant
speed of 8-30 m/s, each track 15-35 s long; 40 % of them change to a neighbouring lane once, with a
4 s cosine-shaped lateral move whose label flips as the centre crosses the lane line. Positions
carry 0.2 m of Gaussian noise, as NGSIM's do, so the smoothing has work to do.

Timed: ``smooth_tracks``, ``find_lane_changes``, ``build_scenarios`` (reading files is timed
with the readers). Printed: rows, vehicles, lane changes, scenarios per split, seconds per
stage, peak RSS of the process and torch's thread count.

    .venv/bin/python benchmarks/bench_extract.py [--rows 1500000] [--seed 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import sys
import time

import numpy as np
import pandas as pd
import torch

from unpred.data.extract import build_scenarios
from unpred.data.lane_changes import find_lane_changes
from unpred.data.report import DataReport
from unpred.data.smoothing import smooth_tracks
from unpred.data.tracks import DT

LANES = 5
LANE_WIDTH_M = 3.7
PERIOD_FRAMES = 9000  # 15 min at 10 Hz
MOVE_FRAMES = 40  # 4 s lateral move
NOISE_M = 0.2


def synthetic_tracks(rows: int, seed: int = 0, periods: int = 3) -> pd.DataFrame:
    """About ``rows`` rows of canonical (raw) tracks; see the module docstring."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(150, 351, size=max(1, rows // 250))
    n = len(lengths)
    period = rng.integers(0, periods, size=n)
    entry = rng.integers(0, PERIOD_FRAMES - lengths)
    lane = rng.integers(1, LANES + 1, size=n)
    speed = rng.uniform(8.0, 30.0, size=n)
    step = np.where(lane == 1, 1, np.where(lane == LANES, -1, rng.choice([-1, 1], size=n)))
    step[rng.random(n) >= 0.4] = 0
    move_start = (lengths * rng.uniform(0.3, 0.6, size=n)).astype(np.int64)

    vehicle = np.repeat(np.arange(n), lengths)
    t = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    phase = np.clip((t - move_start[vehicle]) / MOVE_FRAMES, 0.0, 1.0)
    shift = step[vehicle] * LANE_WIDTH_M * (1.0 - np.cos(np.pi * phase)) / 2.0
    x = LANE_WIDTH_M * (lane[vehicle] - 0.5) + shift
    y = speed[vehicle] * t * DT
    label = lane[vehicle] + np.where(np.abs(shift) >= LANE_WIDTH_M / 2, step[vehicle], 0)
    # Ids count from 1 within each period, in order of entry, as NGSIM's do.
    order = np.lexsort((entry, period))
    vid = np.empty(n, dtype=np.int64)
    vid[order] = np.arange(n) - np.searchsorted(period[order], period[order]) + 1
    return pd.DataFrame(
        {
            "dataset": "bench",
            "period": np.array([f"t{p}" for p in range(periods)], dtype=object)[period[vehicle]],
            "vehicle_id": vid[vehicle],
            "frame": entry[vehicle] + t,
            "x": x + rng.normal(scale=NOISE_M, size=x.size),
            "y": y + rng.normal(scale=NOISE_M, size=x.size),
            "lane": label.astype(np.int64),
            "length": 4.5,
            "width": 1.8,
            "v_class": 2,
        }
    )


def peak_rss_mb() -> float:
    """Peak resident set size of this process (Linux reports KiB, macOS bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0**2 if sys.platform == "darwin" else 1024.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1_500_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the results to this file")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)

    tracks = synthetic_tracks(args.rows, args.seed)
    report = DataReport()
    seconds = {}
    t0 = time.perf_counter()
    smoothed = smooth_tracks(tracks)
    seconds["smooth"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    changes = find_lane_changes(smoothed, report=report)
    seconds["lane_changes"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    batches = build_scenarios(smoothed, changes, report=report)
    seconds["extract"] = time.perf_counter() - t0
    seconds["total"] = sum(seconds.values())

    result = {
        "rows": len(tracks),
        "vehicles": int(tracks[["period", "vehicle_id"]].drop_duplicates().shape[0]),
        "lane_changes": len(changes),
        "scenarios": {name: len(b) for name, b in batches.items()},
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "torch_threads": torch.get_num_threads(),
        "report": report.to_dict(),
    }
    print(f"rows {result['rows']}  vehicles {result['vehicles']}  lane changes {len(changes)}")
    print("scenarios " + ", ".join(f"{k} {v}" for k, v in result["scenarios"].items()))
    print("seconds   " + ", ".join(f"{k} {v:.2f}" for k, v in seconds.items()))
    print(f"peak RSS  {result['peak_rss_mb']:.0f} MB   torch threads {result['torch_threads']}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(result, handle, indent=2)


if __name__ == "__main__":
    main()
