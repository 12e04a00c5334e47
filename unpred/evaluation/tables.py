"""Tables I and II of the paper: MEE of the baseline and unpredictability-aware rewards.

Notation: for each dataset (period) there are n trajectories, and for each trajectory the
MEE (metres, docs/method/evaluation.md) of the plan under the baseline reward theta_w and under the
unpredictability-aware reward theta_w+. A table has one row per dataset,

    n,  mean +- std of MEE_w,  mean +- std of MEE_w+,  % Imp = (MEE_w - MEE_w+) / MEE_w * 100,

and a final row that averages them weighted by n. Control rewards (placebos, other z
measures) add, per control c, the columns ``mee_{c}_mean``, ``mee_{c}_std`` and
``improvement_{c}_pct`` (its improvement over MEE_w). The rows themselves come from
:func:`unpred.evaluation.metrics.table_row` and :func:`~unpred.evaluation.metrics.
weighted_average_row`; this module only lays them out (DataFrame, Markdown, console, files).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd
import torch
from torch import Tensor

from unpred.evaluation.metrics import table_row, weighted_average_row
from unpred.utils.artefacts import atomic_write_text
from unpred.utils.errors import DataError

log = logging.getLogger(__name__)

AVERAGE_ROW = "weighted average"
COLUMNS = (
    "dataset",
    "n",
    "mee_w_mean",
    "mee_w_std",
    "mee_wplus_mean",
    "mee_wplus_std",
    "improvement_pct",
)
MARKDOWN_HEADER = ("Highway", "# Traj.", "MEE_w", "MEE_w+", "% Imp")
MISSING_CELL = "–"  # a dataset with no trajectories has no mean


def results_table(
    per_dataset: Mapping[str, tuple[Tensor, Tensor] | Mapping[str, Tensor]],
    models: Sequence[str] = ("baseline", "unpredictability"),
) -> pd.DataFrame:
    """One row per dataset, in the order given, plus the count-weighted average row.

    ``per_dataset[name]`` is ``(mee_w (n,), mee_wplus (n,))`` or ``{model: mee (n,)}``: the
    per-trajectory MEE of the plans under ``models[0]`` (theta_w), ``models[1]`` (theta_w+)
    and any further ``models[2:]`` (controls, mapping form only), over the same n
    trajectories. Returns the columns :data:`COLUMNS` and those of :func:`control_columns`;
    ``df.attrs`` holds ``models`` and ``pooled_improvement_pct`` (the improvement of the
    pooled means, which the weighted row's ``improvement_pct``, the count-weighted average of
    the rows' improvements, is not).
    """
    if len(models) < 2:
        raise DataError(f"models must name at least the two rewards (w, w+), got {list(models)}")
    if not per_dataset:
        raise DataError("no datasets to tabulate")
    if AVERAGE_ROW in per_dataset:
        raise DataError(f"{AVERAGE_ROW!r} is the name of the last row, not a dataset")
    checked = {name: _checked(name, value, models) for name, value in per_dataset.items()}
    rows = [table_row(name, mee[0], mee[1]) for name, mee in checked.items()]
    average = weighted_average_row(rows, name=AVERAGE_ROW)
    df = pd.DataFrame([*rows, average]).rename(columns={"count": "n"})
    df = df.loc[:, list(COLUMNS)]
    for j, control in enumerate(models[2:], start=2):
        against = [table_row(name, mee[0], mee[j]) for name, mee in checked.items()]
        against.append(weighted_average_row(against, name=AVERAGE_ROW))
        mean, std, imp = control_columns(control)
        df[mean] = [r["mee_wplus_mean"] for r in against]
        df[std] = [r["mee_wplus_std"] for r in against]
        df[imp] = [r["improvement_pct"] for r in against]
    df.attrs["models"] = list(models)
    df.attrs["pooled_improvement_pct"] = average["pooled_improvement_pct"]
    return df


def control_columns(control: str) -> tuple[str, str, str]:
    """The columns of a control model: MEE mean, MEE std, improvement over MEE_w (%)."""
    return f"mee_{control}_mean", f"mee_{control}_std", f"improvement_{control}_pct"


def _checked(
    name: str, value: tuple[Tensor, Tensor] | Mapping[str, Tensor], models: Sequence[str]
) -> list[Tensor]:
    if isinstance(value, Mapping):
        missing = [m for m in models if m not in value]
        if missing:
            raise DataError(f"no MEE of the models {missing}", column=name)
        value = tuple(value[m] for m in models)
    elif len(models) != 2:
        raise DataError(
            f"controls {list(models[2:])} need the mapping form {{model: mee}}", column=name
        )
    return _checked_values(name, value, models)


def _checked_values(
    name: str, values_per_model: Sequence[Tensor], models: Sequence[str]
) -> list[Tensor]:
    """Every MEE vector as float64; a NaN (a failed plan) would poison the mean."""
    if len(values_per_model) != len(models):
        raise DataError(
            f"expected {len(models)} MEE arrays ({', '.join(models)}), got {len(values_per_model)}",
            column=name,
        )
    out = []
    for model, values in zip(models, values_per_model, strict=True):
        values = torch.as_tensor(values, dtype=torch.float64)
        bad = torch.nonzero(~torch.isfinite(values)).flatten()
        if bad.numel():
            raise DataError(
                f"MEE {float(values[bad[0]])} is not finite",
                row=int(bad[0]) + 1,
                column=f"{name} {model}",
            )
        out.append(values)
    if any(v.shape != out[0].shape for v in out):
        raise DataError(
            f"MEE of the models cover different trajectories: {[tuple(v.shape) for v in out]}",
            column=name,
        )
    return out


def _mean_std_cell(mean: float, std: float) -> str:
    if math.isnan(mean):
        return MISSING_CELL
    return f"{mean:.2f} ± {std:.2f}"


def _percent_cell(value: float) -> str:
    return MISSING_CELL if math.isnan(value) else f"{value:.2f} %"


def _controls(df: pd.DataFrame) -> list[str]:
    return list(df.attrs.get("models", [])[2:])


def _cells(df: pd.DataFrame) -> list[list[str]]:
    """The paper's five cells per row, then two per control model, as strings."""
    _require_columns(df)
    out = []
    for _, row in df.iterrows():
        cells = [
            str(row["dataset"]),
            str(int(row["n"])),
            _mean_std_cell(row["mee_w_mean"], row["mee_w_std"]),
            _mean_std_cell(row["mee_wplus_mean"], row["mee_wplus_std"]),
            _percent_cell(row["improvement_pct"]),
        ]
        for control in _controls(df):
            mean, std, imp = control_columns(control)
            cells += [_mean_std_cell(row[mean], row[std]), _percent_cell(row[imp])]
        out.append(cells)
    return out


def _header(df: pd.DataFrame, paper: Sequence[str]) -> list[str]:
    header = list(paper)
    for control in _controls(df):
        header += [f"MEE ({control})", f"% Imp ({control})"]
    return header


def _require_columns(df: pd.DataFrame) -> None:
    wanted = [*COLUMNS, *(c for m in _controls(df) for c in control_columns(m))]
    missing = [c for c in wanted if c not in df.columns]
    if missing:
        raise DataError(f"not a results table: columns {missing} are missing")


def _legend(df: pd.DataFrame) -> str:
    models = df.attrs.get("models", ["baseline", "unpredictability"])
    text = (
        f"MEE in metres, mean ± std over trajectories; MEE_w: {models[0]} reward, "
        f"MEE_w+: {models[1]} reward; % Imp = (MEE_w − MEE_w+) / MEE_w. "
        f"The {AVERAGE_ROW} row weights each dataset by its # Traj."
    )
    if _controls(df):
        text += (
            " Controls (same features as w+, another z): MEE of their plans and % Imp over MEE_w."
        )
    pooled = df.attrs.get("pooled_improvement_pct")
    if pooled is not None and not math.isnan(pooled):
        text += f" The improvement of its pooled means is {pooled:.2f} %."
    return text


def format_markdown(df: pd.DataFrame, title: str, note: str = "") -> str:
    """The paper's layout: ``| Highway | # Traj. | MEE_w | MEE_w+ | % Imp |``, then a legend
    and ``note`` (e.g. the options that produced the table)."""
    header = _header(df, MARKDOWN_HEADER)
    lines = [f"### {title}", "", _markdown_row(header)]
    lines.append("|" + "|".join([":---", *["---:"] * (len(header) - 1)]) + "|")
    lines += [_markdown_row(cells) for cells in _cells(df)]
    lines += ["", _legend(df), ""]
    if note:
        lines += [note, ""]
    return "\n".join(lines)


def _markdown_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |"


def format_console(df: pd.DataFrame, title: str) -> str:
    """A fixed-width text table for a terminal or a log, with the average row set apart."""
    models = df.attrs.get("models", ["baseline", "unpredictability"])
    header = _header(df, ["dataset", "n", f"MEE_w ({models[0]})", f"MEE_w+ ({models[1]})", "% Imp"])
    body = _cells(df)
    widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]

    def line(cells: Sequence[str]) -> str:
        first = cells[0].ljust(widths[0])
        rest = [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        return "  ".join([first, *rest]).rstrip()

    rule = "-" * len(line(header))
    out = [title, rule, line(header), rule]
    for cells in body:
        if cells[0] == AVERAGE_ROW:
            out.append(rule)
        out.append(line(cells))
    out.append(rule)
    return "\n".join(out) + "\n"


def write_table(df: pd.DataFrame, stem: str | Path, title: str, note: str = "") -> dict[str, Path]:
    """Write ``<stem>.md`` (paper layout, ``note`` under it) and ``<stem>.csv`` (full
    precision), atomically.

    Returns ``{"md": path, "csv": path}``. The suffixes are appended, so a stem such as
    ``tables/test.v2`` keeps its dot.
    """
    stem = Path(stem)
    _require_columns(df)
    paths = {
        "md": stem.with_name(stem.name + ".md"),
        "csv": stem.with_name(stem.name + ".csv"),
    }
    atomic_write_text(paths["md"], format_markdown(df, title, note))
    atomic_write_text(paths["csv"], df.to_csv(index=False))
    log.info("wrote %s and %s", paths["md"], paths["csv"])
    return paths
