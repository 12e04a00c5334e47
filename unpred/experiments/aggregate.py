"""Read a whole Hydra sweep folder, tabulate every job, and name the best setting
(docs/method/sweeps.md).

    python -m unpred.experiments.aggregate multirun_dir=MULTIRUN_DIR [metric=train/mee_wplus] \\
        [out=DIR]

A multirun folder holds one subfolder per job, named by its job number (``0/``, ``1/``, ...;
``hydra.sweep.subdir: ${hydra.job.num}`` in conf/hydra), each with

- ``.hydra/overrides.yaml``: the job's overrides, a YAML list such as
  ``["features.t_p=2.0", "features.c=0.5"]``;
- ``metrics.json`` once the job has finished: a JSON object of numbers keyed like
  ``train/mee_wplus``; nested objects are flattened with ``/``.

Everything else in the folder (``multirun.yaml``, launcher logs) is ignored. Each job becomes
one row: ``job``, ``status`` (``ok``; ``missing`` without metrics.json; ``failed`` when
metrics.json cannot be read as numbers; in the written summary, ``incomplete`` when it lacks
the selection metric), one column per override key, one column per metric,
and a ``note`` saying what went wrong. No job is dropped. The best setting is the job with the
lowest value of the selection metric, by default the training MEE of the
unpredictability-aware reward (the paper's rule). The summary is written to ``out`` (by default
the multirun folder); the keys and their defaults are :class:`AggregateConfig` (``--cfg job``
prints them). Hydra's own files go to ``outputs/aggregate/<date_time>`` (conf/aggregate.yaml),
not into the sweep, which may not exist. Exit status 0, or 2 on bad input (one line on stderr
naming the folder or the key).
"""

from __future__ import annotations

import json
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
import pandas as pd
import yaml
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from unpred.utils.artefacts import atomic_write_text
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.errors import ConfigError
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

# named, not __name__, so that `python -m` logs under the package and not "__main__"
log = logging.getLogger("unpred.experiments.aggregate")

DEFAULT_METRIC = "train/mee_wplus"
METRICS_FILE = "metrics.json"
OVERRIDES_FILE = Path(".hydra") / "overrides.yaml"
SUMMARY_STEM = "sweep_summary"
BEST_FILE = "best.json"
# Columns every row has; an override key with one of these names gets an "override:" prefix.
RESERVED = ("job", "status", "note", "overrides")
CONFIG_NAME = "aggregate"
"""The command's config, conf/aggregate.yaml."""


@dataclass
class AggregateConfig:
    """The keys of ``python -m unpred.experiments.aggregate`` (its config's schema)."""

    multirun_dir: str = MISSING  # a Hydra multirun folder (hydra.sweep.dir of the sweep)
    metric: str = DEFAULT_METRIC  # the selection metric: the lowest value is the best job
    out: str | None = None  # folder of the summary and best.json; null: multirun_dir


ConfigStore.instance().store(name=f"{CONFIG_NAME}_schema", node=AggregateConfig)


def job_folders(folder: Path) -> list[Path]:
    """The job subfolders of a multirun folder, in job-number order (2 before 10)."""
    if not folder.is_dir():
        raise ConfigError(f"{folder}: not a folder (expected a Hydra multirun folder)")
    jobs = [p for p in folder.iterdir() if p.is_dir() and p.name.isdigit()]
    if not jobs:
        raise ConfigError(
            f"{folder}: no job subfolders (0/, 1/, ...); is this a Hydra multirun folder?"
        )
    return sorted(jobs, key=lambda p: int(p.name))


def read_overrides(job_dir: Path) -> list[str]:
    """The job's override strings from ``.hydra/overrides.yaml`` ([] when Hydra wrote none)."""
    path = job_dir / OVERRIDES_FILE
    if not path.is_file():
        return []
    try:
        overrides = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({err})") from err
    if overrides is None:
        return []
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise ConfigError(f"{path}: expected a YAML list of 'key=value' strings")
    return overrides


def parse_override(override: str) -> tuple[str, Any]:
    """``"+a.b=2.0"`` -> ``("a.b", 2.0)``: Hydra's ``+``/``++``/``~`` prefixes are dropped.

    Numbers become int or float so that a sweep axis sorts and plots as numbers; anything
    else stays a string. A deletion ``~key`` has the value None.
    """
    key, sep, value = override.partition("=")
    key = key.lstrip("+~").strip()
    if not sep:
        return key, None
    return key, _number_or_text(value.strip())


def _number_or_text(value: str) -> Any:
    for convert in (int, float):
        try:
            return convert(value)
        except ValueError:
            continue
    return value


def flatten_metrics(obj: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """``{"train": {"mee_w": 1.0}}`` -> ``{"train/mee_w": 1.0}``; null -> NaN.

    Raises ValueError naming the key of a value that is not a number.
    """
    flat: dict[str, float] = {}
    for key, value in obj.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten_metrics(value, prefix=f"{name}/"))
        elif value is None:
            flat[name] = math.nan
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            flat[name] = float(value)
        else:
            raise ValueError(f"metric {name!r} is {value!r}, not a number")
    return flat


def read_metrics(job_dir: Path) -> tuple[str, dict[str, float], str]:
    """``(status, metrics, note)`` of one job: ok, missing (no file) or failed (unreadable)."""
    path = job_dir / METRICS_FILE
    if not path.is_file():
        return "missing", {}, f"no {METRICS_FILE}"
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(raw, dict):
            raise ValueError(f"expected a JSON object, got {type(raw).__name__}")
        return "ok", flatten_metrics(raw), ""
    except (ValueError, UnicodeDecodeError) as err:
        return "failed", {}, f"{METRICS_FILE}: {err}"


def collect_jobs(folder: str | Path) -> pd.DataFrame:
    """One row per job of a multirun folder (see the module docstring for the columns).

    Override columns keep the order in which keys first appear, then metric columns likewise;
    an override key that equals a metric or a fixed column name gets an ``override:`` prefix.
    ``df.attrs`` holds ``folder``, ``override_columns`` and ``metric_columns``; the
    ``overrides`` column holds each job's raw list.
    """
    folder = Path(folder)
    records, overrides_by_job, metric_keys = [], [], {}
    for job_dir in job_folders(folder):
        overrides = read_overrides(job_dir)
        status, metrics, note = read_metrics(job_dir)
        if status != "ok":
            log.warning("job %s: %s (%s)", job_dir.name, status, note)
        records.append({"job": int(job_dir.name), "status": status, "note": note, **metrics})
        overrides_by_job.append(overrides)
        metric_keys.update(dict.fromkeys(metrics))
    override_columns = _add_override_columns(records, overrides_by_job, set(metric_keys))
    columns = ["job", "status", *override_columns, *metric_keys, "note"]
    df = pd.DataFrame.from_records(records, columns=columns)
    for key in metric_keys:
        df[key] = df[key].astype(float)
    df["overrides"] = overrides_by_job
    df.attrs.update(
        folder=str(folder), override_columns=override_columns, metric_columns=list(metric_keys)
    )
    return df


def _add_override_columns(
    records: list[dict[str, Any]], overrides_by_job: list[list[str]], metric_keys: set[str]
) -> list[str]:
    """Put each job's parsed overrides into its record; returns the override column names."""
    columns: dict[str, None] = {}
    for record, overrides in zip(records, overrides_by_job, strict=True):
        for override in overrides:
            key, value = parse_override(override)
            column = f"override:{key}" if key in RESERVED or key in metric_keys else key
            columns.setdefault(column, None)
            record[column] = value
    return list(columns)


def metric_columns(df: pd.DataFrame) -> list[str]:
    """The metric columns of a :func:`collect_jobs` table."""
    return list(df.attrs.get("metric_columns", []))


def best_job(df: pd.DataFrame, metric: str = DEFAULT_METRIC) -> dict[str, Any]:
    """The job with the lowest finite ``metric``; ties go to the lower job number.

    Returns ``{"job", "overrides", "metric", "value"}``. Raises ConfigError naming the folder
    when no job has the metric.
    """
    folder = df.attrs.get("folder", "the sweep")
    if metric in metric_columns(df):
        values = df[metric].where(df[metric].map(math.isfinite))
    else:
        values = pd.Series(math.nan, index=df.index)
    if values.isna().all():
        known = ", ".join(metric_columns(df)) or "none"
        raise ConfigError(f"{folder}: no job has the metric {metric!r} (metrics found: {known})")
    best = df.loc[values.idxmin()]
    return {
        "job": int(best["job"]),
        "overrides": list(best["overrides"]),
        "metric": metric,
        "value": float(best[metric]),
    }


def sort_by_metric(df: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Rows by ascending ``metric``, jobs without it last, ties by job number.

    A job whose metrics.json lacks ``metric`` (metrics.json is filled stage by stage, so a run
    that stopped half-way has some) gets the status ``incomplete``.
    """
    ordered = df.sort_values([metric, "job"], na_position="last", kind="stable")
    ordered = ordered.reset_index(drop=True)
    incomplete = (ordered["status"] == "ok") & ordered[metric].isna()
    ordered.loc[incomplete, "status"] = "incomplete"
    ordered.loc[incomplete, "note"] = f"no {metric}"
    return ordered


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "n/a" if math.isnan(value) else f"{value:.6g}"
    return "" if value is None else str(value)


def format_summary_markdown(df: pd.DataFrame, best: dict[str, Any]) -> str:
    """The summary as a Markdown table, headed by the best setting."""
    shown = df.drop(columns="overrides")
    lines = [
        f"### Sweep summary: {df.attrs.get('folder', '')}",
        "",
        _best_line(best),
        "",
        "| " + " | ".join(shown.columns) + " |",
        "|" + "|".join("---:" if c in metric_columns(df) else ":---" for c in shown.columns) + "|",
    ]
    for row in shown.itertuples(index=False):
        cells = [_cell(v).replace("|", "\\|") for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def format_summary_console(df: pd.DataFrame, best: dict[str, Any]) -> str:
    """A fixed-width summary for the terminal, ending with the best setting."""
    shown = df.drop(columns="overrides").map(_cell)
    return shown.to_string(index=False) + "\n\n" + _best_line(best) + "\n"


def _best_line(best: dict[str, Any]) -> str:
    overrides = " ".join(best["overrides"]) or "(no overrides)"
    return (
        f"best: job {best['job']} with {best['metric']} = {best['value']:.6g} (lowest): {overrides}"
    )


def write_summary(
    df: pd.DataFrame, out_dir: str | Path, metric: str = DEFAULT_METRIC
) -> dict[str, Path]:
    """Write ``sweep_summary.csv``, ``sweep_summary.md`` (sorted by ``metric``) and ``best.json``.

    Returns ``{"csv", "md", "best"}`` paths. Nothing is written when no job has the metric.
    """
    best = best_job(df, metric)
    ordered = sort_by_metric(df, metric)
    out_dir = Path(out_dir)
    paths = {
        "csv": out_dir / f"{SUMMARY_STEM}.csv",
        "md": out_dir / f"{SUMMARY_STEM}.md",
        "best": out_dir / BEST_FILE,
    }
    atomic_write_text(paths["csv"], ordered.drop(columns="overrides").to_csv(index=False))
    atomic_write_text(paths["md"], format_summary_markdown(ordered, best))
    atomic_write_text(paths["best"], json.dumps(best, indent=2) + "\n")
    return paths


def aggregate_sweep(options: AggregateConfig) -> dict[str, Path]:
    """Tabulate the sweep the command line names, write the summary and print it.

    Returns the paths written (see :func:`write_summary`); raises :class:`ConfigError` naming
    the folder for a folder that is not a sweep or a sweep without the metric.
    """
    folder = Path(options.multirun_dir)
    df = collect_jobs(folder)
    paths = write_summary(df, Path(options.out) if options.out else folder, options.metric)
    best = best_job(df, options.metric)
    print(format_summary_console(sort_by_metric(df, options.metric), best), end="")
    log.info("wrote %s", ", ".join(str(p) for p in paths.values()))
    return paths


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    """The command: exits 0, or 2 with a one-line error on stderr for a bad sweep folder."""
    aggregate_sweep(build(AggregateConfig, to_plain(cfg), CONFIG_NAME))


if __name__ == "__main__":
    sys.exit(run_app(main))
