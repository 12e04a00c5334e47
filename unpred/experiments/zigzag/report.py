"""The zig-zag experiment's outputs: results/zigzag.{json,md}, figures/zigzag.png, metrics."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

from matplotlib.image import imread

from unpred.evaluation.plots import plot_snapshot, save_figure
from unpred.experiments.zigzag.experiment import ZigzagResult, run_zigzag
from unpred.pipeline.models import AWARE, BASELINE
from unpred.pipeline.stages import FittedReward, ScenarioSets
from unpred.predictor.checkpoint import load_predictor
from unpred.utils.artefacts import atomic_write_text

log = logging.getLogger(__name__)

JSON_NAME = "zigzag.json"
MARKDOWN_NAME = "zigzag.md"
FIGURE_NAME = "zigzag.png"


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
        smoothing_s=float(cfg["preprocess"]["smoothing_s"]),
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
