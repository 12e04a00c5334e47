"""The self-check calibrated: power and false-positive rate of the effect test over replicates.

One job is one replicate of the well-specified check (:mod:`unpred.experiments.well_specified`)
on a training run's scenes and z: new Laplace draws of every demonstration from theta* (seed =
``replicate``), with the planted z weight (``condition: planted``) or none (``absent``, the
null), fitted and compared exactly as that check does; the effect counts as found when the z
reward's median (``statistic``) two-stage interval lies above 0 against the baseline and
against the placebo.
Each job writes one small JSON and skips its work when that file is already there, so a study
resumes from its completed replicates and its results can be committed as they come:

    <out_dir>/replicates/<configuration>/<condition>-<replicate>.json

``<configuration>`` names the options compared (estimator, z source, z_features, z_shrink,
placebo, c_p, c_f: :func:`configuration_name`). Replicates run as a Hydra multirun, in parallel
with the joblib launcher:

    python -m unpred.experiments.calibration -m run_dir=RUN z=observed c_p=3e5 c_f=3e5 \\
        condition=planted,absent 'replicate=range(20)' [hydra/launcher=joblib]
    python -m unpred.experiments.calibration_report out_dir=RUN/calibration

The report (:mod:`unpred.experiments.calibration_report`) gives power and false-positive rate
with their 95 % binomial intervals per configuration. Keys and defaults:
:class:`CalibrationConfig` (``--cfg job`` prints them); Hydra's files go to
``<run_dir>/calibration/hydra/<date_time>``. Exit status 0, or 2 on bad input.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from unpred.experiments.known_answer import effect_of_z
from unpred.experiments.two_stage import check_plans
from unpred.experiments.well_specified import (
    BOOTSTRAPS,
    PLACEBO_SOURCES,
    check,
    feature_overrides_of,
)
from unpred.irl.estimator import DEMONSTRATION, check_method
from unpred.unpredictability.sources import SHUFFLED
from unpred.utils.artefacts import atomic_write_text
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.errors import ConfigError
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

log = logging.getLogger(__name__)

CONFIG_NAME = "calibration"
CONDITIONS = ("planted", "absent")
"""theta* with the planted z weight, or with none (the null hypothesis; "null" would read as
YAML's null on a command line)."""
OPTION_KEYS = (
    "estimator",
    "z",
    "z_features",
    "z_shrink",
    "placebo",
    "c_p",
    "c_f",
    "theta_pz",
    "bootstrap",
    "plans",
)
"""The options that make one configuration of the study (its replicates are pooled)."""
FORMER_OPTIONS = {"bootstrap": "linearised", "plans": "cold"}
"""The value of each option added after the first replicates: what a record without it used,
and the value a configuration's name leaves out (so the earlier names stay valid)."""


@dataclass
class CalibrationConfig:
    """The keys of ``python -m unpred.experiments.calibration`` (its config's schema)."""

    run_dir: str = MISSING  # a run of train.py whose scenes and z the replicates use
    out_dir: str | None = None  # the study's folder (null: <run_dir>/calibration)
    condition: str = "planted"  # planted (theta_pz > 0 in theta*) or absent (0: the null)
    replicate: int = 0  # the replicate: the seed of its draws, placebo and resamples
    theta_pz: float = 3.0  # the planted weight of phi_pz under condition planted
    estimator: str = DEMONSTRATION  # irl.method of every fit: demonstration or optimum
    z: str = "observed"  # the run's z source
    z_features: str | None = None  # replaces features.z_features (null: the run's)
    z_shrink: str | None = None  # replaces features.z_shrink (null: the run's)
    placebo: str = SHUFFLED  # the placebo z: shuffled or stratified
    c_p: float | None = None  # replaces the run's c_p (null: the run's)
    c_f: float | None = None  # replaces the run's c_f (null: the run's)
    resamples: int = 50  # bootstrap resamples of every fit (two-stage intervals)
    bootstrap: str = "linearised"  # resampled weights: linearised, or refit (a fit each)
    plans: str = "continued"  # two-stage plans: continued (from the fitted), cold or linearised
    statistic: str = "median"  # of the two-stage interval that decides

    def __post_init__(self) -> None:
        if self.condition not in CONDITIONS:
            raise ConfigError(f"condition={self.condition!r}; expected one of {CONDITIONS}")
        if self.replicate < 0:
            raise ConfigError(f"replicate must be >= 0, got {self.replicate}")
        if not self.theta_pz > 0:
            raise ConfigError(f"theta_pz must be > 0 (the planted weight), got {self.theta_pz}")
        if self.placebo not in PLACEBO_SOURCES:
            raise ConfigError(f"placebo={self.placebo!r}; expected one of {PLACEBO_SOURCES}")
        if self.resamples < 2:
            raise ConfigError(f"resamples must be >= 2, got {self.resamples}")
        check_method(self.estimator, "estimator")
        if self.bootstrap not in BOOTSTRAPS:
            raise ConfigError(f"bootstrap={self.bootstrap!r}; expected one of {BOOTSTRAPS}")
        check_plans(self.plans, "plans")
        if self.bootstrap == "refit" and self.estimator != DEMONSTRATION:
            raise ConfigError("bootstrap=refit needs estimator=demonstration")

    def study_dir(self) -> Path:
        return Path(self.out_dir) if self.out_dir else Path(self.run_dir) / "calibration"


ConfigStore.instance().store(name=f"{CONFIG_NAME}_schema", node=CalibrationConfig)


def configuration_name(options: dict[str, Any]) -> str:
    """A folder name for a configuration, e.g. ``demonstration_observed_zf-run_zs-ratio_
    shuffled_cp3e+05_cf3e+05_pz3`` (``run``: the run's own value)."""

    def short(value: Any) -> str:
        if value is None:
            return "run"
        if isinstance(value, float):
            return f"{value:g}"
        return str(value)

    o = options
    return (
        f"{o['estimator']}_{o['z']}_zf-{short(o['z_features'])}_zs-{short(o['z_shrink'])}_"
        f"{o['placebo']}_cp{short(o['c_p'])}_cf{short(o['c_f'])}_pz{short(o['theta_pz'])}"
        + "".join(
            f"_{o[key]}" for key, former in FORMER_OPTIONS.items() if o.get(key, former) != former
        )
    )


def replicate_path(options: CalibrationConfig) -> Path:
    values = asdict(options)
    name = configuration_name({k: values[k] for k in OPTION_KEYS})
    return (
        options.study_dir()
        / "replicates"
        / name
        / f"{options.condition}-{options.replicate:03d}.json"
    )


def run_replicate(options: CalibrationConfig) -> dict[str, Any]:
    """One replicate's record (also written to :func:`replicate_path`), or the one already
    there: {"options", "condition", "replicate", "found", "ci_low_vs_baseline",
    "ci_low_vs_placebo", intervals and medians of both comparisons, "theta", "mee",
    "counts", "seconds"}."""
    path = replicate_path(options)
    if path.is_file():
        log.info("replicate already done: %s", path)
        return json.loads(path.read_text())
    feature_overrides = feature_overrides_of(options)
    planted = options.theta_pz if options.condition == "planted" else 0.0
    tick = time.perf_counter()
    _, _, numbers = check(
        Path(options.run_dir),
        theta_pz=planted,
        theta_fz=0.0,
        resamples=options.resamples,
        seed=options.replicate,
        z=options.z,
        statistic=options.statistic,
        feature_overrides=feature_overrides,
        placebo=options.placebo,
        estimator=options.estimator,
        bootstrap=options.bootstrap,
        plans=options.plans,
    )
    seconds = time.perf_counter() - tick
    decide = {
        reference: numbers["comparisons"][reference]["two_stage"][options.statistic]
        for reference in ("baseline", "placebo")
    }
    values = asdict(options)
    record = {
        "options": {k: values[k] for k in OPTION_KEYS},
        "condition": options.condition,
        "replicate": options.replicate,
        "statistic": options.statistic,
        "resamples": options.resamples,
        "found": effect_of_z(decide["baseline"]["ci_low"], decide["placebo"]["ci_low"])[0],
        **{
            f"{key}_vs_{reference}": _finite(decide[reference][key])
            for reference in decide
            for key in ("ci_low", "ci_high")
        },
        "theta_star": numbers["theta_star"],
        "theta": numbers["theta"],
        "fit_status": numbers["fit_status"],
        "mee": numbers["mee"],
        "counts": numbers["counts"],
        "run_config": {k: numbers[k] for k in ("c_p", "c_f", "z_shrink", "z_features")},
        "seconds": seconds,
        "seconds_by_part": numbers["seconds"],
    }
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    log.info("replicate %s: found %s in %.0f s -> %s", path.stem, record["found"], seconds, path)
    return record


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    """The command: one replicate per job (a multirun gives many)."""
    options = build(CalibrationConfig, to_plain(cfg), CONFIG_NAME)
    torch.set_num_threads(1)
    record = run_replicate(options)
    print(f"{options.condition} replicate {options.replicate}: effect found {record['found']}")


if __name__ == "__main__":
    sys.exit(run_app(main))
