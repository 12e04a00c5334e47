"""The IDM known-answer check over world seeds: how often the planted caution is found.

    python -m unpred.experiments.idm_seeds runs_dir=outputs/synthetic out_dir=DIR \\
        [seeds=[0,1,2,3,4]] [split=test] [statistic=median]

The known-answer check (:mod:`unpred.experiments.known_answer`) compares one world with the
planted caution and one without. This command reads the evaluated pairs of several world seeds,
``<runs_dir>/known_answer_seed<seed>_effect{True,False}`` (``run_name``, a pattern with the
fields ``{seed}`` and ``{effect}``; made by ``train.py
experiment=known_answer seed=<seed> run_name=...`` and ``evaluate.py evaluation=known_answer``,
docs/selfcheck.md), and counts, per z-aware model, the seeds on which it is **found** (the lower
ends of its median two-stage intervals against the baseline and the placebo both above 0, the
rule of the calibration study) with the effect and without it. The target: found on at
least 80 % of the seeds with the effect (4 of 5) and at most 20 % without (1 of 5). The labels
control (the generator's erratic label as z) is compared with the baseline only, since no
placebo is fitted for it: it shows what a perfect z would give.

Writes ``<out_dir>/idm_seeds.json`` (one object per model: ``found_with`` / ``n_seeds``, their
share and exact 95 % interval, the same ``_without`` over the same seeds, ``meets_targets`` and
every seed's lower ends) and ``idm_seeds.md`` (the tables, with the command and commit).
Seeds whose folders are missing or not evaluated are skipped with a warning. Exit status 0
when the first model of ``models`` meets the targets, 1 when not, 2 on bad input (no seed
with both worlds evaluated).
"""

from __future__ import annotations

import json
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from unpred.experiments.calibration_report import provenance_of, rate
from unpred.experiments.known_answer import PLACEBO, run_metrics, two_stage_by_pair
from unpred.pipeline.models import AWARE, BASELINE
from unpred.utils.artefacts import atomic_write_text
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.errors import ConfigError, DataError
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

log = logging.getLogger(__name__)

CONFIG_NAME = "idm_seeds"
WITH_TARGET, WITHOUT_TARGET = 0.8, 0.2
RUN_NAME = "known_answer_seed{seed}_effect{effect}"
"""The run folder of one world (``run_name`` of its train.py)."""
LABELS = "labels"


@dataclass
class IdmSeedsConfig:
    """The keys of ``python -m unpred.experiments.idm_seeds``."""

    runs_dir: str = MISSING  # the folder holding known_answer_seed<S>_effect{True,False}/
    out_dir: str = MISSING  # where idm_seeds.json and idm_seeds.md go
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    split: str = "test"
    statistic: str = "median"
    models: list[str] = field(
        default_factory=lambda: [AWARE, "unpredictability_before_start"]
    )  # the z-aware models counted (the first decides the exit status)
    placebo: str = PLACEBO
    # The folder of one world under runs_dir, with the fields {seed} and {effect}; quote it on
    # the command line: "run_name='known_answer_seed{seed}_effect{effect}_mine'".
    run_name: str = RUN_NAME


ConfigStore.instance().store(name=f"{CONFIG_NAME}_schema", node=IdmSeedsConfig)


def _lows(joint: dict, model: str, placebo: str | None) -> dict[str, float]:
    """Lower ends of ``model``'s improvement over the baseline (and the placebo); NaN where
    the comparison was not evaluated."""
    out = {"vs_baseline": joint.get((BASELINE, model), {}).get("low", math.nan)}
    if placebo is not None:
        out["vs_placebo"] = joint.get((placebo, model), {}).get("low", math.nan)
    return out


def _found(lows: dict[str, float]) -> bool:
    return all(v > 0 for v in lows.values())  # NaN (not evaluated) is never found


def read_seeds(
    runs_dir: Path, seeds: list[int], split: str, statistic: str, run_name: str = RUN_NAME
) -> dict[int, dict[str, dict]]:
    """seed -> {"on": two-stage intervals, "off": ...} of every seed whose two worlds are
    both evaluated (the others are skipped with a warning)."""
    out = {}
    for seed in seeds:
        dirs = {w: runs_dir / run_name.format(seed=seed, effect=e)
                for w, e in (("on", True), ("off", False))}  # fmt: skip
        try:
            out[seed] = {
                w: two_stage_by_pair(run_metrics(d), split, statistic) for w, d in dirs.items()
            }
        except DataError as err:
            log.warning("seed %d skipped: %s", seed, err)
    return out


def summarise(
    per_seed: dict[int, dict[str, dict]], models: list[str], placebo: str
) -> list[dict[str, Any]]:
    """One object per model (and the labels control): counts, shares, intervals, targets."""
    rows = []
    for model in [*models, LABELS]:
        against = None if model == LABELS else placebo
        seeds = []
        for seed, worlds in per_seed.items():
            lows = {w: _lows(worlds[w], model, against) for w in ("on", "off")}
            if any(math.isnan(v) for w in lows.values() for v in w.values()):
                log.warning("seed %d: %s not compared in both worlds; left out", seed, model)
                continue
            seeds.append({"seed": seed, **{w: {**lows[w], "found": _found(lows[w])}
                                           for w in ("on", "off")}})  # fmt: skip
        with_hits = sum(s["on"]["found"] for s in seeds)
        without_hits = sum(s["off"]["found"] for s in seeds)
        share_with, ci_with = rate(with_hits, len(seeds))
        share_without, ci_without = rate(without_hits, len(seeds))
        rows.append(
            {
                "model": model,
                "against": [BASELINE] if against is None else [BASELINE, against],
                "found_with": with_hits,
                "found_without": without_hits,
                "n_seeds": len(seeds),
                "share_with": share_with,
                "share_with_ci": ci_with,
                "share_without": share_without,
                "share_without_ci": ci_without,
                "meets_targets": bool(seeds)
                and share_with >= WITH_TARGET
                and share_without <= WITHOUT_TARGET,
                "seeds": seeds,
            }
        )
    return rows


def _low(value: float) -> str:
    return f"{value:+.4f}"


def markdown(rows: list[dict[str, Any]], provenance: dict[str, str], statistic: str) -> str:
    lines = [
        "# The IDM known-answer check over world seeds",
        "",
        f"Found: the lower ends of the {statistic} two-stage intervals of MEE_a - MEE_model "
        "(m) above 0 against every model named. Target: found with the effect on at least "
        f"{WITH_TARGET:.0%} of the seeds, without it on at most {WITHOUT_TARGET:.0%}.",
        "",
        "| model | against | found with the effect [95 %] | found without [95 %] | targets |",
        "|---|---|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | {', '.join(r['against'])} | {r['found_with']} / {r['n_seeds']} "
            f"{_ci(r['share_with_ci'])} | {r['found_without']} / {r['n_seeds']} "
            f"{_ci(r['share_without_ci'])} | {'met' if r['meets_targets'] else 'not met'} |"
        )
    lines += ["", "Lower ends per seed (m), with the effect / without it:", ""]
    lines += ["| model | seed | vs baseline | vs placebo |", "|---|---:|---|---|"]
    for r in rows:
        for s in r["seeds"]:
            placebo = (
                f"{_low(s['on']['vs_placebo'])} / {_low(s['off']['vs_placebo'])}"
                if "vs_placebo" in s["on"]
                else "-"
            )
            lines.append(
                f"| {r['model']} | {s['seed']} | {_low(s['on']['vs_baseline'])} / "
                f"{_low(s['off']['vs_baseline'])} | {placebo} |"
            )
    lines += ["", f"Made by `{provenance['command']}` at commit {provenance['commit']}, "
              f"{provenance['date']}.", ""]  # fmt: skip
    return "\n".join(lines)


def _ci(ci: list[float | None]) -> str:
    return "" if ci[0] is None else f"[{ci[0]:.2f}, {ci[1]:.2f}]"


def idm_seeds(options: IdmSeedsConfig) -> int:
    """Write the report; the exit status of the command (module docstring)."""
    if not options.models:
        raise ConfigError("models: name at least one z-aware model")
    runs_dir, out_dir = Path(options.runs_dir), Path(options.out_dir)
    try:
        expected = options.run_name.format(seed="<seed>", effect="{True,False}")
    except (KeyError, IndexError, ValueError) as err:
        raise ConfigError(
            f"run_name={options.run_name!r}: only the fields {{seed}} and {{effect}} ({err})"
        ) from err
    per_seed = read_seeds(
        runs_dir, list(options.seeds), options.split, options.statistic, options.run_name
    )
    if not per_seed:
        raise DataError(
            f"no seed with both worlds evaluated (expected {expected}/metrics.json)",
            file=runs_dir,
        )
    rows = summarise(per_seed, list(options.models), options.placebo)
    provenance = {
        **provenance_of(out_dir),
        "command": f"python -m unpred.experiments.idm_seeds runs_dir={runs_dir} out_dir={out_dir}"
        + ("" if options.run_name == RUN_NAME else f" \"run_name='{options.run_name}'\""),
    }
    atomic_write_text(out_dir / "idm_seeds.json", json.dumps(rows, indent=2) + "\n")
    text = markdown(rows, provenance, options.statistic)
    atomic_write_text(out_dir / "idm_seeds.md", text)
    print(text)
    return 0 if rows[0]["meets_targets"] else 1


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    """The command: exits 0 when the first model meets the targets, 1 when not, 2 on bad
    input."""
    sys.exit(idm_seeds(build(IdmSeedsConfig, to_plain(cfg), CONFIG_NAME)))


if __name__ == "__main__":
    sys.exit(run_app(main))
