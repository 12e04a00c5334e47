"""The calibration study's report: power and false-positive rate per configuration.

    python -m unpred.experiments.calibration_report out_dir=RUN/calibration [report_dir=DIR]

Reads every replicate of ``<out_dir>/replicates/<configuration>/`` (written by
:mod:`unpred.experiments.calibration`) and writes to ``report_dir`` (default
``<out_dir>/report``):
- ``calibration.json``: a list, one object per configuration: its ``options`` (and
  ``features``, the z features' hyperparameters as the replicates ran them), ``power`` (the
  share of planted replicates in which the effect was found) and ``false_positive_rate`` (the
  share of absent-effect (null) replicates in which it was), their exact (Clopper-Pearson)
  95 % intervals ``power_ci`` and ``false_positive_rate_ci``, ``n_planted``, ``n_null``, the
  mean seconds of a replicate, ``enough_replicates`` (at least 10 per condition) and
  ``meets_targets`` (enough replicates, power >= 0.8 and false-positive rate <= 0.1);
- ``calibration.md``: the same as a table, with the command, commit and date that made it;
- ``calibration.png``: both rates with their intervals per configuration;
- ``agreement.json`` (and a second table of ``calibration.md``): for each pair of
  configurations that differ in one option, how often their verdicts agree on the replicates
  both ran, and how far the deciding lower ends move (:func:`agreement`): the evidence that a
  cheaper option (``plans: continued``) gives the same error rates as the one it replaces.
A rate with no replicate is null. Exit status 0, or 2 when there is no replicate to read.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig
from scipy.stats import binomtest

from unpred.experiments.calibration import FORMER_OPTIONS
from unpred.utils.artefacts import atomic_write_bytes, atomic_write_text
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.errors import DataError
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

log = logging.getLogger(__name__)

CONFIG_NAME = "calibration_report"
POWER_TARGET, FALSE_POSITIVE_TARGET = 0.8, 0.1
MIN_REPLICATES = 10  # per condition, before a configuration is judged against the targets
CONFIDENCE = 0.95


@dataclass
class CalibrationReportConfig:
    """The keys of ``python -m unpred.experiments.calibration_report``."""

    out_dir: str = MISSING  # the study's folder (holds replicates/)
    report_dir: str | None = None  # where the report goes (null: <out_dir>/report)


ConfigStore.instance().store(name=f"{CONFIG_NAME}_schema", node=CalibrationReportConfig)


def rate(found: int, n: int) -> tuple[float | None, list[float | None]]:
    """(found / n, exact 95 % interval); (None, [None, None]) when n = 0."""
    if n == 0:
        return None, [None, None]
    ci = binomtest(found, n).proportion_ci(confidence_level=CONFIDENCE, method="exact")
    return found / n, [float(ci.low), float(ci.high)]


def read_replicates(out_dir: Path) -> dict[str, list[dict[str, Any]]]:
    """Configuration name -> its replicate records, in file order."""
    folder = out_dir / "replicates"
    records: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for path in sorted(folder.glob("*/*.json")):
        try:
            record = json.loads(path.read_text())
            record["found"], record["condition"], record["options"]  # noqa: B018
        except (ValueError, KeyError) as err:
            raise DataError(f"not a calibration replicate ({err})", file=path) from None
        records[path.parent.name].append(record)
    if not records:
        raise DataError(f"no replicates under {folder}; run unpred.experiments.calibration first")
    return dict(records)


def summarise(records: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One object of ``calibration.json`` per configuration (module docstring)."""
    out = []
    for name, reps in records.items():
        planted = [r for r in reps if r["condition"] == "planted"]
        null = [r for r in reps if r["condition"] == "absent"]
        power, power_ci = rate(sum(r["found"] for r in planted), len(planted))
        fpr, fpr_ci = rate(sum(r["found"] for r in null), len(null))
        seconds = [r["seconds"] for r in reps if r.get("seconds") is not None]
        out.append(
            {
                "configuration": name,
                "options": reps[0]["options"],
                "features": reps[0].get("run_config"),
                "statistic": reps[0].get("statistic"),
                "resamples": reps[0].get("resamples"),
                "power": power,
                "power_ci": power_ci,
                "false_positive_rate": fpr,
                "false_positive_rate_ci": fpr_ci,
                "n_planted": len(planted),
                "n_null": len(null),
                "mean_seconds": sum(seconds) / len(seconds) if seconds else None,
                "enough_replicates": min(len(planted), len(null)) >= MIN_REPLICATES,
                "meets_targets": bool(
                    min(len(planted), len(null)) >= MIN_REPLICATES
                    and power >= POWER_TARGET
                    and fpr <= FALSE_POSITIVE_TARGET
                ),
            }
        )
    return out


def agreement(records: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Pairs of configurations whose options differ in one key only, compared on the
    replicates both ran (same condition and number: the same draws and fits when the key only
    changes the intervals, e.g. ``plans`` or ``bootstrap``): how often the verdicts agree and
    how far the deciding intervals' lower ends move. One object per pair: the two
    configurations, ``differs_in``, ``n_matched``, ``verdicts_agree``, and the largest
    ``max_shift_ci_low_vs_baseline`` / ``_vs_placebo`` (m)."""
    names = sorted(records)
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            oa, ob = records[a][0]["options"], records[b][0]["options"]
            keys = sorted(set(oa) | set(ob))
            differs = [
                k
                for k in keys
                if oa.get(k, FORMER_OPTIONS.get(k)) != ob.get(k, FORMER_OPTIONS.get(k))
            ]
            if len(differs) != 1:
                continue
            by_key = {(r["condition"], r["replicate"]): r for r in records[b]}
            pairs = [
                (r, by_key[(r["condition"], r["replicate"])])
                for r in records[a]
                if (r["condition"], r["replicate"]) in by_key
            ]
            if not pairs:
                continue
            row: dict[str, Any] = {
                "configurations": [a, b],
                "differs_in": differs[0],
                "n_matched": len(pairs),
                "verdicts_agree": sum(ra["found"] == rb["found"] for ra, rb in pairs),
            }
            for reference in ("baseline", "placebo"):
                key = f"ci_low_vs_{reference}"
                shifts = [
                    abs(ra[key] - rb[key])
                    for ra, rb in pairs
                    if ra.get(key) is not None and rb.get(key) is not None
                ]
                row[f"max_shift_{key}"] = max(shifts) if shifts else None
            out.append(row)
    return out


def agreement_markdown(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    lines = [
        "### Configurations that differ in one option, on the same replicates",
        "",
        "| configurations | differs in | matched | verdicts agree | max shift of the lower "
        "end vs baseline / placebo (m) |",
        "|:---|:---|---:|---:|---:|",
    ]
    for r in rows:
        shifts = " / ".join(
            "-" if r[k] is None else f"{r[k]:.4f}"
            for k in ("max_shift_ci_low_vs_baseline", "max_shift_ci_low_vs_placebo")
        )
        lines.append(
            f"| {r['configurations'][0]} vs {r['configurations'][1]} | {r['differs_in']} | "
            f"{r['n_matched']} | {r['verdicts_agree']} | {shifts} |"
        )
    return "\n".join([*lines, ""])


def _share(value: float | None, ci: list[float | None]) -> str:
    if value is None:
        return "-"
    return f"{value:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def _verdict(row: dict[str, Any]) -> str:
    if not row["enough_replicates"]:
        return f"too few replicates (< {MIN_REPLICATES} per condition)"
    return "met" if row["meets_targets"] else "not met"


def markdown(rows: list[dict[str, Any]], provenance: dict[str, str]) -> str:
    lines = [
        "### Calibration of the well-specified effect test",
        "",
        "| configuration | planted | power [95 %] | null | false-positive rate [95 %] | "
        "s / replicate | targets |",
        "|:---|---:|---:|---:|---:|---:|:---:|",
    ]
    for r in rows:
        seconds = "-" if r["mean_seconds"] is None else f"{r['mean_seconds']:.0f}"
        lines.append(
            f"| {r['configuration']} | {r['n_planted']} | {_share(r['power'], r['power_ci'])} | "
            f"{r['n_null']} | {_share(r['false_positive_rate'], r['false_positive_rate_ci'])} | "
            f"{seconds} | {_verdict(r)} |"
        )
    lines += [
        "",
        f"Found: the z reward's {rows[0]['statistic']} two-stage interval lies above 0 against "
        "the baseline and against the placebo. Intervals: exact binomial (Clopper-Pearson). "
        f"Targets: power >= {POWER_TARGET}, false-positive rate <= {FALSE_POSITIVE_TARGET}.",
        "",
        f"Made by `{provenance['command']}` at commit {provenance['commit']} on "
        f"{provenance['date']}.",
        "",
    ]
    return "\n".join(lines)


def figure(rows: list[dict[str, Any]]) -> bytes:
    """PNG: power and false-positive rate with their intervals, one row per configuration."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 0.6 * len(rows) + 1.6), sharey=True)
    ys = list(range(len(rows)))
    for ax, key, target, title in (
        (axes[0], "power", POWER_TARGET, "power (planted)"),
        (axes[1], "false_positive_rate", FALSE_POSITIVE_TARGET, "false-positive rate (null)"),
    ):
        for y, r in zip(ys, rows, strict=True):
            if r[key] is None:
                continue
            low, high = r[f"{key}_ci"]
            ax.errorbar(r[key], y, xerr=[[r[key] - low], [high - r[key]]], fmt="o", capsize=3)
        ax.axvline(target, color="grey", linestyle="--", linewidth=1)
        ax.set_xlim(-0.02, 1.02)
        ax.set_title(title)
    axes[0].set_yticks(ys, [r["configuration"] for r in rows], fontsize=7)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def provenance_of(out_dir: Path) -> dict[str, str]:
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return {
        "command": f"python -m unpred.experiments.calibration_report out_dir={out_dir}",
        "commit": commit,
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
    }


def write_report(out_dir: Path, report_dir: Path | None = None) -> list[dict[str, Any]]:
    """Read the replicates, write calibration.{json,md,png}; returns the JSON's list."""
    report_dir = report_dir or out_dir / "report"
    records = read_replicates(out_dir)
    rows = summarise(records)
    pairs = agreement(records)
    atomic_write_text(report_dir / "calibration.json", json.dumps(rows, indent=1) + "\n")
    atomic_write_text(report_dir / "agreement.json", json.dumps(pairs, indent=1) + "\n")
    text = markdown(rows, provenance_of(out_dir)) + agreement_markdown(pairs)
    atomic_write_text(report_dir / "calibration.md", text)
    atomic_write_bytes(report_dir / "calibration.png", figure(rows))
    return rows


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    options = build(CalibrationReportConfig, to_plain(cfg), CONFIG_NAME)
    out_dir = Path(options.out_dir)
    report_dir = Path(options.report_dir) if options.report_dir else None
    write_report(out_dir, report_dir)
    report = (report_dir or out_dir / "report") / "calibration.md"
    print(report.read_text())


if __name__ == "__main__":
    sys.exit(run_app(main))
