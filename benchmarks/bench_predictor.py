"""Predictor throughput: training samples/s of plain and frame-grouped batches, z queries/s,
and the z path against a plain one.

The world is the default synthetic one (generated into a temporary folder, read back through
the NGSIM reader and smoothed), or a tracks table given with ``--tracks`` (pickle or parquet);
the lane-change scenarios come from the real extraction. The network is the reference
architecture; its weights do not change the cost, so it is not trained first.

- training: optimizer steps at batch 128 (half MSE, half NLL + cross-entropy), samples/s, with
  plain batches (``predictor.data.batching=sample``) and with frame-grouped ones whose shared
  histories are encoded once (``frame``), on the same samples, and their ratio
  ``predictor_train_speedup``;
- z: ``compute_z`` (de-duplicated queries, shared encodings, 1-step decode) and
  ``compute_z_reference`` (every query alone, a full 25-step decode) on the same scenarios,
  checked to agree, with the ratio of their times (``--z-window`` picks ``predictor.z.window``;
  track ends are excluded with the margin of ``--smoothing`` s of smoothing).

With ``--quality RUN_DIR`` it also trains (or reuses) the predictor with the default config
(conf/predictor/cslstm.yaml, conf/trainer/default.yaml) on the world, reports its test RMSE
beside constant velocity, and the mean z of the generator's erratic drivers over that of the
normal ones on all lane-change scenarios (synthetic world only: the labels are its
``erratic-{period}.csv``).

With ``--train-quality RUN_DIR`` it trains the stage with both batchings for the same epochs
(default config, ``--seeds``, ``--quality-override``) and checks that their test RMSE agrees
within the seed-to-seed noise.

    .venv/bin/python benchmarks/bench_predictor.py --json bench_predictor.json
    .venv/bin/python benchmarks/bench_predictor.py --train-quality runs/batching
    .venv/bin/python benchmarks/bench_predictor.py --quality runs/predictor_default
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
import yaml
from omegaconf import OmegaConf

from unpred.data.extract import build_scenarios
from unpred.data.lane_changes import find_lane_changes
from unpred.data.readers.ngsim import read_ngsim
from unpred.data.report import DataReport
from unpred.data.scenarios import ScenarioBatch
from unpred.data.smoothing import smooth_tracks
from unpred.data.synthetic import SyntheticConfig, generate_world
from unpred.predictor.checkpoint import load_predictor
from unpred.predictor.datamodule import BATCHINGS, DataConfig, PredictorDataModule
from unpred.predictor.lit import LitPredictor
from unpred.predictor.samples import SamplingConfig, TrackIndex
from unpred.predictor.training import EVALUATION, STAGE_DIR, train_or_load_predictor
from unpred.unpredictability.measure import compute_z, compute_z_reference

log = logging.getLogger("bench_predictor")
CONF = Path(__file__).resolve().parents[1] / "conf"


def synthetic_tracks(
    duration_s: float, periods: list[str], smoothing_s: float
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The default synthetic world (``duration_s`` per period), read and smoothed.

    Returns the tracks and the erratic labels (period, vehicle_id, erratic).
    """
    report = DataReport()
    with tempfile.TemporaryDirectory() as folder:
        generate_world(folder, SyntheticConfig(duration_s=duration_s), periods=periods)
        tables, labels = [], []
        for p in periods:
            tables.append(
                read_ngsim(
                    Path(folder) / f"trajectories-{p}.txt",
                    dataset="synthetic",
                    period=p,
                    report=report,
                    timezone="UTC",
                )
            )
            erratic = pd.read_csv(Path(folder) / f"erratic-{p}.csv")
            labels.append(erratic.assign(period=p)[["period", "vehicle_id", "erratic"]])
    tracks = smooth_tracks(pd.concat(tables, ignore_index=True), smoothing_s=smoothing_s)
    return tracks, pd.concat(labels, ignore_index=True)


def all_scenarios(tracks: pd.DataFrame, limit: int, seed: int) -> ScenarioBatch:
    report = DataReport()
    changes = find_lane_changes(tracks, report=report)
    splits = build_scenarios(
        tracks,
        changes,
        before_s=2.0,
        after_s=5.0,
        centreline_band_m=100.0,
        split_fractions=(0.7, 0.8),
        report=report,
    )
    scenes = ScenarioBatch.concat([b for b in splits.values() if len(b)], split="all")
    if 0 < limit < len(scenes):
        keep = np.sort(np.random.default_rng(seed).choice(len(scenes), limit, replace=False))
        scenes = scenes.select(keep.tolist())
    return scenes


def training_speed(
    tracks: pd.DataFrame, steps: int, batch_size: int, repeats: int
) -> dict[str, float]:
    """Training samples/s of plain and frame-grouped batches (forward + backward + clip + Adam).

    One sample set (the default ``predictor.data``: 20,000 training samples drawn with seed 0),
    batched both ways; each run times ``steps`` batches from a fresh seeded network, collation
    included, the first half with the MSE loss and the second with NLL + cross-entropy. The
    runs alternate between the two batchings ``repeats`` times; the median of each is kept.
    """
    dm = PredictorDataModule(tracks, SamplingConfig(), DataConfig(batch_size=batch_size))
    dm.setup()
    rates: dict[str, list[float]] = {b: [] for b in BATCHINGS}
    histories: dict[str, float] = {}
    for r in range(repeats):
        for batching in BATCHINGS if r % 2 == 0 else BATCHINGS[::-1]:
            dm.data = replace(dm.data, batching=batching)
            torch.manual_seed(0)
            lit = LitPredictor(training={"pretrain_epochs": 1, "train_epochs": 1, "lr": 1e-3})
            opt = lit.configure_optimizers()
            loader = iter(dm.train_dataloader())
            n, encoded = 0, 0
            start = time.perf_counter()
            for i in range(steps):
                batch = next(loader)
                # current_epoch is 0 outside a Trainer: switch phases by hand to time both.
                lit.training_config = replace(
                    lit.training_config, pretrain_epochs=int(i < steps // 2)
                )
                loss, _ = lit.training_loss(batch)
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(lit.parameters(), 10.0)
                opt.step()
                n += len(batch)
                encoded += batch.hist.shape[0] + (
                    batch.nbrs.shape[0] if batching == "sample" else 0
                )
            rates[batching].append(n / (time.perf_counter() - start))
            histories[batching] = encoded / n
    plain, frame = (float(np.median(rates[b])) for b in BATCHINGS)
    return {
        "train_samples_per_s": plain,
        "train_frame_samples_per_s": frame,
        "predictor_train_speedup": frame / plain,
        "train_histories_per_sample": histories["sample"],
        "train_frame_histories_per_sample": histories["frame"],
        "train_rates_sample": rates["sample"],
        "train_rates_frame": rates["frame"],
    }


def training_quality(
    tracks: pd.DataFrame, run_dir: Path, seeds: list[int], overrides: list[str]
) -> dict[str, Any]:
    """Test RMSE of the stage trained with plain and with frame-grouped batches, equal epochs.

    The default config (conf/predictor/cslstm.yaml, conf/trainer/default.yaml) plus
    ``overrides`` (``key=value`` under ``predictor``), once per seed and batching, each in its
    own folder of ``run_dir`` (a finished run there is reused). The two batchings agree within
    noise when, at every horizon, the difference of their mean RMSE over the seeds is no larger
    than the largest difference between two seeds of one batching.
    """
    out: dict[str, Any] = {}
    rmse: dict[str, list[list[float]]] = {b: [] for b in BATCHINGS}
    for seed in seeds:
        for batching in BATCHINGS:
            cfg = OmegaConf.create(
                {
                    "seed": seed,
                    "predictor": OmegaConf.load(CONF / "predictor" / "cslstm.yaml"),
                    "trainer": OmegaConf.load(CONF / "trainer" / "default.yaml"),
                }
            )
            cfg.trainer.enable_progress_bar = False
            for key, value in [("training.seed", seed), ("data.batching", batching)] + [
                tuple(o.split("=", 1)) for o in overrides
            ]:
                OmegaConf.update(cfg, f"predictor.{key}", yaml.safe_load(str(value)))
            folder = run_dir / f"{batching}-seed{seed}"
            start = time.perf_counter()
            train_or_load_predictor(cfg, tracks, folder)
            out[f"train_quality_seconds_{batching}_seed{seed}"] = time.perf_counter() - start
            metrics = json.loads((folder / STAGE_DIR / EVALUATION).read_text())
            rmse[batching].append([metrics[f"rmse_{h}s"] for h in range(1, 6)])
            out[f"train_quality_cv_rmse_5s_seed{seed}"] = metrics["cv_rmse_5s"]
    same = True
    print("test RMSE (m), equal epochs     " + "  ".join(f" {h} s " for h in range(1, 6)))
    for batching in BATCHINGS:
        for seed, row in zip(seeds, rmse[batching], strict=True):
            print(f"  {batching:<6} batches, seed {seed:<5} " + "  ".join(f"{v:.3f}" for v in row))
    for h in range(1, 6):
        values = {b: np.array([row[h - 1] for row in rmse[b]]) for b in BATCHINGS}
        diff = float(values["frame"].mean() - values["sample"].mean())
        noise = max(float(v.max() - v.min()) for v in values.values())
        out[f"train_quality_rmse_{h}s_sample"] = float(values["sample"].mean())
        out[f"train_quality_rmse_{h}s_frame"] = float(values["frame"].mean())
        out[f"train_quality_rmse_{h}s_difference"] = diff
        out[f"train_quality_rmse_{h}s_seed_spread"] = noise
        same &= abs(diff) <= noise
        print(f"  {h} s: frame - sample {diff:+.3f} m, seed-to-seed spread {noise:.3f} m")
    out["train_quality_same_within_noise"] = bool(same) if len(seeds) > 1 else None
    print(
        "same test RMSE within noise: "
        + ("needs two seeds or more" if len(seeds) < 2 else ("yes" if same else "NO"))
    )
    return out


def quality(
    tracks: pd.DataFrame,
    labels: pd.DataFrame | None,
    index: TrackIndex,
    run_dir: Path,
    smoothing_s: float,
) -> dict[str, float]:
    """Default-budget predictor: test RMSE beside constant velocity, erratic/normal mean z."""
    cfg = OmegaConf.create(
        {
            "seed": 0,
            "predictor": OmegaConf.load(CONF / "predictor" / "cslstm.yaml"),
            "trainer": OmegaConf.load(CONF / "trainer" / "default.yaml"),
        }
    )
    start = time.perf_counter()
    path = train_or_load_predictor(cfg, tracks, run_dir)
    out = {"train_or_load_seconds": time.perf_counter() - start}
    metrics = json.loads((run_dir / STAGE_DIR / EVALUATION).read_text())
    for h in range(1, 6):
        out[f"rmse_{h}s"] = metrics[f"rmse_{h}s"]
        out[f"cv_rmse_{h}s"] = metrics[f"cv_rmse_{h}s"]
    print("test RMSE (m)     " + "  ".join(f"{h} s" for h in range(1, 6)))
    print("CS-LSTM           " + "  ".join(f"{out[f'rmse_{h}s']:.2f}" for h in range(1, 6)))
    print("const. velocity   " + "  ".join(f"{out[f'cv_rmse_{h}s']:.2f}" for h in range(1, 6)))
    if labels is None:
        return out
    scenes = all_scenarios(tracks, limit=0, seed=0)
    lit = load_predictor(path)
    erratic = labels.set_index(["period", "vehicle_id"])["erratic"]
    ids = scenes.neighbour_ids.numpy()
    keys = [(p, int(v)) for p, row in zip(scenes.period, ids, strict=True) for v in row]
    flag = np.array([erratic.get(k, 0) for k in keys]).reshape(ids.shape)
    present = scenes.neighbour_mask.numpy() & (ids >= 0)[:, :, None]
    # conf/predictor/cslstm.yaml may leave predictor.z to the schema's defaults.
    z_cfg = OmegaConf.to_container(cfg.predictor, resolve=True).get("z", {})
    for measure in ("error", "sigma"):
        z, _ = compute_z(lit, index, scenes, {**z_cfg, "measure": measure}, smoothing_s=smoothing_s)
        zs, suffix = z.numpy(), "" if measure == "error" else "_sigma"
        for name, value in (("erratic", 1), ("normal", 0)):
            sel = present & (flag == value)[:, :, None]
            out[f"mean_z{suffix}_{name}"] = float(zs[sel].mean())
            out[f"steps_{name}"] = int(sel.sum())
        ratio = out[f"mean_z{suffix}_erratic"] / out[f"mean_z{suffix}_normal"]
        out[f"erratic_over_normal_z{suffix}"] = ratio
        print(
            f"mean z ({measure}) erratic {out[f'mean_z{suffix}_erratic']:.3f} m "
            f"({out['steps_erratic']} steps), normal {out[f'mean_z{suffix}_normal']:.3f} m "
            f"({out['steps_normal']}): ratio {ratio:.2f}"
        )
    return out


def z_throughput(
    index: TrackIndex, scenes: ScenarioBatch, z_batch: int, window: str, smoothing_s: float
) -> dict[str, Any]:
    """``compute_z`` against ``compute_z_reference`` on ``scenes``: times, counts, agreement."""
    lit = LitPredictor()
    # Untrained means are exactly constant velocity (zero-initialised residual): randomise the
    # output layer so that the agreement check below exercises the encodings.
    torch.nn.init.normal_(lit.model.op.weight, std=0.05)
    z_cfg = {"batch_size": z_batch, "window": window}
    start = time.perf_counter()
    z_fast, report = compute_z(lit, index, scenes, z_cfg, smoothing_s=smoothing_s)
    fast_s = time.perf_counter() - start
    start = time.perf_counter()
    z_plain, plain_report = compute_z_reference(lit, index, scenes, z_cfg, smoothing_s=smoothing_s)
    plain_s = time.perf_counter() - start
    max_diff = float((z_fast - z_plain).abs().max())

    figures = {
        "scenarios": len(scenes),
        "z_window": window,
        "z_queries": report["queries"],
        "z_computed": report["computed"],
        "z_track_edge": report["track_edge"],
        "z_unique_queries": report["unique_queries"],
        "z_histories_encoded": report["histories_encoded"],
        "z_reference_histories_encoded": plain_report["histories_encoded"],
        "z_seconds": fast_s,
        "z_reference_seconds": plain_s,
        "z_queries_per_s": report["queries"] / fast_s,
        "z_reference_queries_per_s": report["queries"] / plain_s,
        "z_speedup": plain_s / fast_s,
        "z_max_abs_difference": max_diff,
    }
    print(f"scenarios                  {figures['scenarios']}")
    print(
        f"z queries                  {report['queries']} ({report['unique_queries']} unique, "
        f"{report['no_history']} without history, {report['track_edge']} at a track edge)"
    )
    print(
        f"histories encoded          {report['histories_encoded']} vs "
        f"{plain_report['histories_encoded']} plain"
    )
    print(f"z path                     {fast_s:.2f} s, {figures['z_queries_per_s']:,.0f} queries/s")
    print(
        f"plain reference            {plain_s:.2f} s, "
        f"{figures['z_reference_queries_per_s']:,.0f} queries/s"
    )
    print(f"speed-up                   {figures['z_speedup']:.1f}x (max |dz| {max_diff:.2e} m)")
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tracks", type=Path, help="a smoothed tracks table (.pkl/.parquet)")
    parser.add_argument("--duration", type=float, default=180.0, help="synthetic s per period")
    parser.add_argument("--periods", nargs="+", default=["t0", "t1", "t2"])
    parser.add_argument("--scenes", type=int, default=0, help="scenarios for z (0: all)")
    parser.add_argument("--train-steps", type=int, default=20)
    parser.add_argument("--train-repeats", type=int, default=3, help="timed runs per batching")
    parser.add_argument(
        "--train-quality", type=Path, help="train both batchings here and compare test RMSE"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument(
        "--quality-override",
        nargs="*",
        default=[],
        help="predictor keys for --train-quality, e.g. data.max_train_samples=5000",
    )
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--z-batch", type=int, default=4096)
    parser.add_argument("--z-window", choices=["trailing", "before_start"], default="trailing")
    parser.add_argument(
        "--smoothing", type=float, default=0.5, help="smoothing width T of the tracks"
    )
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--quality", type=Path, help="train/reuse the default predictor here")
    parser.add_argument("--skip-z", action="store_true", help="time the training alone")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    labels = None
    if args.tracks is None:
        tracks, labels = synthetic_tracks(args.duration, args.periods, args.smoothing)
    elif args.tracks.suffix == ".parquet":
        tracks = pd.read_parquet(args.tracks)
    else:
        tracks = pd.read_pickle(args.tracks)
    index = TrackIndex(tracks)
    train = training_speed(tracks, args.train_steps, args.batch_size, args.train_repeats)
    figures = {"threads": torch.get_num_threads(), "rows": len(tracks), **train}
    print(f"torch threads              {figures['threads']}")
    print(f"tracks rows                {figures['rows']}")
    for batching, key in (("plain", "sample"), ("frame", "frame")):
        rate = train["train_samples_per_s" if key == "sample" else "train_frame_samples_per_s"]
        runs = ", ".join(f"{r:,.0f}" for r in train[f"train_rates_{key}"])
        print(
            f"training, {batching} batches    {rate:,.0f} samples/s (batch {args.batch_size}, "
            f"median of {runs})"
        )
    print(
        f"training speed-up          {train['predictor_train_speedup']:.2f}x (histories encoded "
        f"per sample {train['train_frame_histories_per_sample']:.2f} vs "
        f"{train['train_histories_per_sample']:.2f})"
    )
    if not args.skip_z:
        figures.update(
            z_throughput(
                index,
                all_scenarios(tracks, args.scenes, seed=0),
                args.z_batch,
                args.z_window,
                args.smoothing,
            )
        )
    if args.quality:
        figures.update(quality(tracks, labels, index, args.quality, args.smoothing))
    if args.train_quality:
        figures.update(
            training_quality(tracks, args.train_quality, args.seeds, args.quality_override)
        )
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
