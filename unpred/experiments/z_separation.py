"""How well z tells erratic drivers from steady ones, as its look-back t_n grows.

On a training run of the synthetic world (whose generator labels its erratic drivers,
``erratic-<period>.csv``), z is recomputed with the run's predictor for each look-back t_n and
each window (``trailing``: the paper's z at every step; ``before_start``: one value per
neighbour from the window that ends at the scenario start), and the neighbour series
((scenario, slot) with the neighbour present) of a split are compared by label:

- ``ratio``: mean over erratic series of the series' mean z, over the same for the others;
- ``auc``: the probability that an erratic series' mean z exceeds a steady one's (ties count
  half), 0.5 for no separation, 1 for complete;
- ``overlap``: the overlapping coefficient of the two distributions of series means (the
  shared area of their histograms on common bins), 1 for identical, 0 for disjoint.

    python -m unpred.experiments.z_separation run_dir=RUN_DIR [t_n_s=[0.2,0.5,1.0,2.0]] \\
        [windows=[trailing,before_start]] [split=test] [out=report.md]

Only the z options named here change; the rest of ``predictor.z`` is the run's. Writes nothing
into the run (the z here is not stored); exit status 0, or 2 on bad input.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from unpred.data.scenarios import ScenarioBatch
from unpred.pipeline.run import load_run_config
from unpred.pipeline.stages import data_stage, predictor_stage
from unpred.predictor.checkpoint import load_predictor
from unpred.predictor.samples import TrackIndex
from unpred.unpredictability.measure import WINDOWS, ZConfig, compute_z
from unpred.unpredictability.sources import erratic_labels
from unpred.utils.artefacts import atomic_write_text
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.errors import ConfigError
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

log = logging.getLogger(__name__)

CONFIG_NAME = "z_separation"
"""The command's config, conf/z_separation.yaml."""


@dataclass
class ZSeparationConfig:
    """The keys of ``python -m unpred.experiments.z_separation`` (its config's schema)."""

    run_dir: str = MISSING  # a train.py run of the synthetic world
    t_n_s: list[float] = field(default_factory=lambda: [0.2, 0.5, 1.0, 2.0])  # look-backs
    windows: list[str] = field(default_factory=lambda: ["trailing", "before_start"])
    split: str = "test"  # the lane changes whose neighbours are compared
    bins: int = 40  # histogram bins of the overlapping coefficient
    out: str | None = None  # also write the report to this file


ConfigStore.instance().store(name=f"{CONFIG_NAME}_schema", node=ZSeparationConfig)


def series_means(z: torch.Tensor, mask: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Mean z over the present steps of each (scenario, slot) series: z, mask (N, M, K+1) ->
    (values (S,), flat (S,) positions of the present series in the N*M series)."""
    present = mask.reshape(-1, mask.shape[-1]).cpu().numpy()
    values = z.reshape(-1, z.shape[-1]).cpu().numpy()
    rows = np.flatnonzero(present.any(axis=1))
    sums = (values[rows] * present[rows]).sum(axis=1)
    return sums / present[rows].sum(axis=1), rows


def erratic_series(scenes: ScenarioBatch, erratic: dict[str, set[int]]) -> np.ndarray:
    """(N * M,) bool: the slot's vehicle is labelled erratic in its period."""
    ids = scenes.neighbour_ids.cpu().numpy()
    flags = [
        [int(i) in erratic.get(str(period), set()) for i in row]
        for period, row in zip(scenes.period, ids, strict=True)
    ]
    return np.asarray(flags, dtype=bool).reshape(-1)


def separation(erratic: np.ndarray, steady: np.ndarray, bins: int = 40) -> dict[str, float]:
    """ratio of means, AUC and overlapping coefficient of two samples of series means."""
    if erratic.size == 0 or steady.size == 0:
        raise ConfigError("z separation needs erratic and steady neighbours in the split")
    # AUC by ranks (Mann-Whitney U / (n1 n2)), ties counted half.
    both = np.concatenate([erratic, steady])
    order = both.argsort(kind="mergesort")
    ranks = np.empty(both.size)
    sorted_values = both[order]
    edges = np.flatnonzero(np.r_[True, sorted_values[1:] != sorted_values[:-1], True])
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        ranks[order[lo:hi]] = 0.5 * (lo + hi - 1) + 1.0
    u = ranks[: erratic.size].sum() - erratic.size * (erratic.size + 1) / 2
    auc = u / (erratic.size * steady.size)
    grid = np.linspace(both.min(), both.max() + 1e-12, bins + 1)
    p = np.histogram(erratic, grid)[0] / erratic.size
    q = np.histogram(steady, grid)[0] / steady.size
    steady_mean = float(steady.mean())
    return {
        "erratic_mean": float(erratic.mean()),
        "steady_mean": steady_mean,
        "ratio": float(erratic.mean()) / steady_mean if steady_mean > 0 else float("inf"),
        "auc": float(auc),
        "overlap": float(np.minimum(p, q).sum()),
        "n_erratic": int(erratic.size),
        "n_steady": int(steady.size),
    }


def z_separation(options: ZSeparationConfig) -> tuple[list[dict[str, Any]], str]:
    """(rows, Markdown report): one row per (window, t_n) with :func:`separation`'s numbers."""
    unknown = sorted(set(options.windows) - set(WINDOWS))
    if unknown:
        raise ConfigError(f"windows: {unknown} unknown; expected some of {WINDOWS}")
    run_dir = Path(options.run_dir)
    cfg = load_run_config(run_dir)
    prepared = data_stage(cfg)
    checkpoint = predictor_stage(cfg, prepared, run_dir)
    base = build(ZConfig, cfg["predictor"]["z"], "predictor.z")
    model = load_predictor(checkpoint, map_location=base.torch_device())
    index = TrackIndex(prepared.load_tracks())
    scenes = prepared.load_scenarios(options.split)
    labels = erratic_series(scenes, erratic_labels(cfg["data"]["root"], cfg["data"]["periods"]))
    rows = []
    for window in options.windows:
        for t_n in options.t_n_s:
            config = replace(base, t_n_s=float(t_n), window=window)
            z, _ = compute_z(
                model, index, scenes, config, smoothing_s=float(cfg["preprocess"]["smoothing_s"])
            )
            means, flat = series_means(z, scenes.neighbour_mask)
            # A neighbour without any z (no full history anywhere) says nothing either way.
            measured = means > 0
            is_erratic = labels[flat][measured]
            values = means[measured]
            numbers = separation(values[is_erratic], values[~is_erratic], options.bins)
            rows.append({"window": window, "t_n_s": float(t_n), **numbers})
            log.info("z separation %s t_n = %g s: %s", window, t_n, numbers)
    lines = [
        f"### z of erratic and steady neighbours ({options.split} lane changes of {run_dir})",
        "",
        "| window | t_n (s) | mean z erratic (m) | mean z steady (m) | ratio | AUC | overlap | "
        "series (erratic / steady) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['window']} | {r['t_n_s']:g} | {r['erratic_mean']:.4f} | {r['steady_mean']:.4f}"
            f" | {r['ratio']:.2f} | {r['auc']:.3f} | {r['overlap']:.2f} | {r['n_erratic']} / "
            f"{r['n_steady']} |"
        )
    lines += [
        "",
        "Series: (scenario, slot) with the neighbour present and some z computed; their mean z"
        " over the window's steps. AUC: P(erratic series' mean > steady one's).",
        "",
    ]
    return rows, "\n".join(lines)


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    """The command: prints the report (exit 0), or one line and exit 2 on bad input."""
    options = build(ZSeparationConfig, to_plain(cfg), CONFIG_NAME)
    torch.set_num_threads(1)
    _, text = z_separation(options)
    print(text)
    if options.out is not None:
        atomic_write_text(Path(options.out), text)


if __name__ == "__main__":
    sys.exit(run_app(main))
