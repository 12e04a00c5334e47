"""Which options produced a run's tables: the ones that separate this package's method from
the paper's (conf/method/paper.yaml) and the likelihood each reward was fitted by.

Every results table carries :func:`options_note` under it, and ``results/configuration.json``
holds :func:`configuration` in full, so a table read on its own says how it was made.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from unpred.irl.estimator import DEMONSTRATION, OPTIMUM
from unpred.pipeline.models import ModelSpec

PAPER_VALUES: dict[str, str] = {
    "irl.method": DEMONSTRATION,
    "features.form": "paper",
    "features.z_shrink": "subtract",
    "features.z_features": "paper",
    "predictor.z.window": "trailing",
    "predictor.z.track_edges": "keep",
}
"""Each option's paper value (conf/method/paper.yaml, and the paper's likelihood)."""

REPORTED: tuple[str, ...] = (*PAPER_VALUES, "predictor.z.t_n_s", "features.c_p", "features.c_f")
"""The options every table names."""


def _lookup(cfg: Mapping[str, Any], dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def configuration(cfg: Mapping[str, Any], specs: Mapping[str, ModelSpec]) -> dict[str, Any]:
    """{"options": {key: value}, "paper_values": {key: value}, "differs_from_paper": [keys],
    "estimators": {model: method}}; a key absent from ``cfg`` (an older run) is None."""
    options = {key: _lookup(cfg, key) for key in REPORTED}
    if options["irl.method"] is None:
        options["irl.method"] = DEMONSTRATION  # runs from before the option existed
    differs = [k for k, v in PAPER_VALUES.items() if options[k] is not None and options[k] != v]
    return {
        "options": options,
        "paper_values": dict(PAPER_VALUES),
        "differs_from_paper": differs,
        "estimators": {name: spec.estimator for name, spec in specs.items()},
    }


def options_note(cfg: Mapping[str, Any], specs: Mapping[str, ModelSpec]) -> str:
    """One line for under a table, e.g. "Options: irl.method=demonstration, ..., c_f=2e4;
    differ from the paper's: features.z_shrink (subtract). Fitted at the optimum: ..."."""
    conf = configuration(cfg, specs)
    parts = [f"{key}={_short(value)}" for key, value in conf["options"].items()]
    line = "Options: " + ", ".join(parts) + "."
    if conf["differs_from_paper"]:
        changed = ", ".join(f"{k} (paper: {PAPER_VALUES[k]})" for k in conf["differs_from_paper"])
        line += f" Not the paper's: {changed}."
    else:
        line += " All as the paper's."
    by_optimum = [m for m, e in conf["estimators"].items() if e == OPTIMUM]
    if by_optimum and len(by_optimum) < len(conf["estimators"]):
        line += f" Fitted at the planner's optimum: {', '.join(by_optimum)}; others by the paper's."
    return line


def estimator_metrics(specs: Mapping[str, ModelSpec]) -> dict[str, float]:
    """``irl/{model}/estimator_optimum``: 1 for a fit at the optimum, 0 for the paper's
    (metrics.json holds numbers only)."""
    return {f"irl/{m}/estimator_optimum": float(s.estimator == OPTIMUM) for m, s in specs.items()}


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
