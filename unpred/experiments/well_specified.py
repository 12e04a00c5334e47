"""The well-specified known-answer check: drivers who optimise a known z-aware reward.

The synthetic world's drivers follow IDM, which the reward family describes only loosely, so
a failure of :mod:`unpred.experiments.known_answer` cannot tell a pipeline that misses a
planted effect from an effect the model cannot express. Here the truth is in the model class.
On a training run's own scenes, with z from one of the run's z sources (``z``: the
generator's erratic labels, ``labels`` of ``experiment=known_answer``, by default; ``observed``
for the predictor's own z, the whole pipeline but the drivers), every ego's actions are
replaced by one draw from the Laplace model N(u*, (-H(theta*; u*))^-1) of a known reward
theta* (:mod:`unpred.irl.sampling`). theta*'s phi_d..phi_f weights are the run's baseline
weights; its phi_pz and phi_fz weights are planted. The neighbours are left as recorded, so
their z stays valid. Then, as the pipeline does:

1. fit theta_w (5 features), theta_z (7, that z) and theta_placebo (7, that z shuffled across
   neighbours and scenarios,
   :func:`unpred.unpredictability.sources.shuffled_z`) on the drawn training lane
   changes, with theta*'s feature normaliser (so that the learned weights are in theta*'s
   units);
2. plan the drawn test lane changes under each and compare the z reward with the other two
   by MEE, with the paired interval (weights fixed) and the two-stage intervals of the mean
   and the median difference (:mod:`unpred.evaluation.two_stage_intervals`, from the linearised
   bootstrap of every fit over the same resamples); the check decides on the median's
   (``statistic``).

With planted weights the z reward should beat both; with both at 0 it should not beat the
placebo. It may still beat the baseline then: two extra features can absorb the baseline's
misfit, whatever z they read (the paper's own caveat), and only the placebo tells that
flexibility from z's information.
Scenarios whose plan under theta* is not a strict maximum (H not negative definite) have no
Laplace model and are left out (counted in the report).

    python -m unpred.experiments.well_specified run_dir=RUN_DIR [z=labels] [theta_pz=3.0] \\
        [theta_fz=0.0] [c_p=C] [c_f=C] [resamples=100] [statistic=median] [seed=0] \\
        [plans=cold|continued|linearised] [grad_tol=TOL] [grad_test=weights|relative] \\
        [out=report.md]

``c_p`` and ``c_f`` replace the run's feature hyperparameters of that name (only phi_pz and
phi_fz read them, so theta*'s baseline weights keep their meaning). Exit status 0 when the
check passes, 1 when it fails, 2 on bad input (one line on stderr naming the key or file). The
keys and their defaults are :class:`WellSpecifiedConfig` (``--cfg job`` prints them); Hydra's
own files go to ``RUN_DIR/well_specified/<date_time>`` (conf/well_specified.yaml).
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from unpred.data.scenarios import ScenarioBatch
from unpred.evaluation.metrics import mean_euclidean_error
from unpred.evaluation.statistics import paired_statistics
from unpred.evaluation.two_stage_intervals import STATISTICS, two_stage_intervals
from unpred.experiments.known_answer import effect_of_z, position, run_check
from unpred.experiments.two_stage import PLAN_STARTS, mee_under_weights
from unpred.irl import combine
from unpred.irl.estimator import DEMONSTRATION, check_method, fit_reward
from unpred.irl.sampling import sample_laplace_demonstrations
from unpred.irl.uncertainty import (
    bootstrap_theta,
    linearised_bootstrap,
    linearised_bootstrap_scores,
    used_demonstrations,
)
from unpred.pipeline.run import load_run_config, run_stages
from unpred.pipeline.stages import feature_config, fit_normaliser, irl_section
from unpred.planning.planner import PlannerConfig, plan
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import BASELINE_FEATURES, FEATURE_NAMES, FeatureConfig
from unpred.reward.linear import LinearReward
from unpred.unpredictability.sources import SHUFFLED, STRATIFIED, placebo_rng, placebo_z
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.errors import DataError
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

log = logging.getLogger(__name__)

Z_ONLY_FEATURE_KEYS = ("c_p", "c_f", "eps_gap2", "z_shrink", "z_features")
"""Feature hyperparameters that only phi_pz and phi_fz read."""
PLACEBO_SOURCES = (SHUFFLED, STRATIFIED)
"""The placebos the check can compare with (unpred.unpredictability.sources)."""

CONFIG_NAME = "well_specified"
"""The command's config, conf/well_specified.yaml."""


@dataclass
class WellSpecifiedConfig:
    """The keys of ``python -m unpred.experiments.well_specified`` (its config's schema)."""

    run_dir: str = MISSING  # a run of train.py (experiment=known_answer for z=labels)
    theta_pz: float = 3.0  # planted weight of phi_pz in theta*
    theta_fz: float = 0.0  # planted weight of phi_fz in theta*
    z: str = "labels"  # the run's z source: labels, observed, ...
    statistic: str = "median"  # of the two-stage interval that decides: median or mean
    c_p: float | None = None  # replaces the run's c_p (null: the run's)
    c_f: float | None = None  # replaces the run's c_f (null: the run's)
    z_shrink: str | None = None  # replaces features.z_shrink (null: the run's)
    z_features: str | None = None  # replaces features.z_features (null: the run's)
    placebo: str = SHUFFLED  # the placebo z: shuffled or stratified
    estimator: str = DEMONSTRATION  # the likelihood of every fit: demonstration or optimum
    bootstrap: str = "linearised"  # resampled weights: linearised or refit (a fit per resample)
    plans: str = "continued"  # two-stage plans: continued (from the fitted), cold or linearised
    resamples: int = 100  # linearised-bootstrap resamples of every fit (two-stage intervals)
    grad_tol: float | None = None  # replaces the run's planner.grad_tol (null: the run's)
    grad_test: str | None = None  # replaces the run's planner.grad_test (null: the run's)
    seed: int = 0  # of the Laplace draws, the placebo's shuffle and the resamples
    out: str | None = None  # also write the report to this file


ConfigStore.instance().store(name=f"{CONFIG_NAME}_schema", node=WellSpecifiedConfig)


def with_ego_actions(scenes: ScenarioBatch, actions: torch.Tensor) -> ScenarioBatch:
    """``scenes`` whose ego drives ``actions`` (N, K, 2) from its x_0 (states rolled out)."""
    x0 = scenes.ego_states[:, 0]
    states = torch.cat([x0[:, None], rollout(x0, actions.to(x0))], dim=1)
    return replace(scenes, ego_actions=actions.to(x0), ego_states=states)


def laplace_demonstrations(
    scenes: ScenarioBatch,
    reward: LinearReward,
    planner: PlannerConfig,
    generator: torch.Generator,
) -> tuple[ScenarioBatch, dict[str, int]]:
    """The scenes with each ego's actions drawn from the Laplace model of ``reward``.

    Returns (the kept scenes, counts): a scenario is kept when its plan converged and
    H(theta*) there is negative definite.
    """

    n, k = len(scenes), scenes.horizon
    optimum = plan(scenes, reward, planner)

    def derivatives(index: torch.Tensor, actions: torch.Tensor):
        sub = scenes.select(index)
        return feature_derivatives(
            sub, actions.view(-1, k, 2), reward.config, reward.normaliser, reward.features
        )

    u_star = optimum.actions.reshape(n, 2 * k)
    G, Hs = derivatives(torch.arange(n), u_star)
    _, A = combine(reward.theta.to(G), G, Hs)
    strict = torch.linalg.cholesky_ex(A)[1] == 0
    del A
    keep = torch.nonzero(strict & optimum.converged).flatten()
    kept = scenes.select(keep)
    if len(kept) == 0:
        raise DataError("no scenario's plan under theta* is a strict maximum")
    at_optimum = (G[keep], Hs[keep])
    del G, Hs

    def kept_derivatives(index: torch.Tensor, actions: torch.Tensor):
        return derivatives(keep[index], actions)

    sample = sample_laplace_demonstrations(
        u_star[keep], reward.theta, kept_derivatives, generator, at_optimum=at_optimum
    )
    drawn = sample.negative_definite
    out = with_ego_actions(kept, sample.actions.view(-1, k, 2)).select(drawn)
    counts = {
        "scenarios": n,
        "not_strict_maxima": int((~strict).sum()),
        "not_converged": int((~optimum.converged).sum()),
        "redrawn": int(sample.redrawn),
        "kept": len(out),
    }
    return out, counts


def _fit(
    train: ScenarioBatch, features, config, normaliser, irl_config, estimator, planner, fitted
):
    """(result, G, Hs) of one fit by ``estimator`` (``irl.method``) on ``train``; ``fitted``:
    the models fitted before it on the same demonstrations (``fit_reward``'s warm start)."""
    G, Hs = feature_derivatives(train, train.ego_actions, config, normaliser, features)
    result = fit_reward(
        G, Hs, train, features, config, normaliser, irl_config, estimator, planner, None, fitted
    )
    return result, G, Hs


BOOTSTRAPS = ("linearised", "refit")


def _bootstrap(result, G, Hs, resamples: int, seed: int, how: str, irl_config):
    """The bootstrap of a fit's weights over its demonstrations: ``linearised`` (one scoring
    step per resample; from its own scores for a fit at the optimum) or ``refit`` (a full fit
    of the paper's likelihood per resample, so that a weight can leave its bound at 0)."""
    if how == "refit":
        if result.method != DEMONSTRATION:
            raise DataError("bootstrap=refit needs estimator=demonstration")
        G, Hs = used_demonstrations(G, Hs, result)
        names = result.feature_names
        return bootstrap_theta(
            G, Hs, irl_config.paper(), names, result.theta, n_resamples=resamples, seed=seed
        )
    if result.method == DEMONSTRATION:
        return linearised_bootstrap(G, Hs, result, n_resamples=resamples, seed=seed)
    return linearised_bootstrap_scores(result.scores, result, n_resamples=resamples, seed=seed)


def check(
    run_dir: Path,
    theta_pz: float = 3.0,
    theta_fz: float = 0.0,
    resamples: int = 100,
    seed: int = 0,
    z: str = "labels",
    statistic: str = "median",
    feature_overrides: dict[str, Any] | None = None,
    placebo: str = SHUFFLED,
    estimator: str = DEMONSTRATION,
    bootstrap: str = "linearised",
    plans: str = "continued",
    grad_tol: float | None = None,
    grad_test: str | None = None,
) -> tuple[bool, str, dict[str, Any]]:
    """(passed, Markdown report, numbers) of the well-specified check on one training run,
    with z from the run's source ``z``, decided on the two-stage interval of ``statistic``.

    ``feature_overrides`` replaces feature hyperparameters of the run (e.g. ``c_p``): theta*'s
    phi_d..phi_f weights stay the run's baseline weights, so only keys that leave those five
    features unchanged (``Z_ONLY_FEATURE_KEYS``) keep theta* meaningful; with ``z_features:
    increment`` the planted weights are those of the increments. ``placebo`` is the z source
    of the placebo fit (``PLACEBO_SOURCES``). ``estimator``: the likelihood of all three fits
    (``irl.method``: demonstration, the paper's, or optimum). ``bootstrap``: how the weights
    of the two-stage intervals are resampled (``BOOTSTRAPS``). ``plans``: how the
    two-stage intervals' plans are made (``PLAN_STARTS``: ``cold`` from the planner's neutral
    starts, ``continued`` from each model's plan under its fitted weights, ``linearised`` that
    plan moved to first order). ``grad_tol`` and ``grad_test`` replace the run's planner
    stopping test for every plan of the check (the draws' optima, the fits' plans and the
    two-stage plans), to show that a verdict does not rest on how tightly the plans are
    solved. The numbers hold ``seconds``, the time of each part (draws, fits, plans,
    two_stage).
    """
    check_method(estimator, "estimator")
    if bootstrap not in BOOTSTRAPS:
        raise DataError(f"bootstrap {bootstrap!r}; expected one of {BOOTSTRAPS}")
    if plans not in PLAN_STARTS:
        raise DataError(f"plans {plans!r}; expected one of {PLAN_STARTS}")
    seconds = {"draws": 0.0, "fits": 0.0, "plans": 0.0, "two_stage": 0.0}
    clock = time.perf_counter()

    def lap(part: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[part] += now - clock
        clock = now

    if statistic not in STATISTICS:
        raise DataError(f"statistic {statistic!r}; expected one of {sorted(STATISTICS)}")
    if placebo not in PLACEBO_SOURCES:
        raise DataError(f"placebo {placebo!r}; expected one of {PLACEBO_SOURCES}")
    planner_overrides = {
        key: value
        for key, value in (("grad_tol", grad_tol), ("grad_test", grad_test))
        if value is not None
    }
    # The planner's own checks, before any stage runs.
    build(PlannerConfig, planner_overrides, "planner")
    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    stages = run_stages(cfg, run_dir, None)
    if z not in stages.sources or "baseline" not in stages.rewards:
        raise DataError(
            f"the run has no {z!r} z source or no baseline reward (its sources: "
            f"{sorted(stages.sources)}); for 'labels' train it with experiment=known_answer",
            file=run_dir / "run_config.yaml",
        )
    config = feature_config(cfg)
    if feature_overrides:
        unknown = set(feature_overrides) - set(Z_ONLY_FEATURE_KEYS)
        if unknown:
            raise DataError(
                f"feature overrides {sorted(unknown)} change the baseline features; only "
                f"{Z_ONLY_FEATURE_KEYS} can be overridden"
            )
        config = build(FeatureConfig, {**config.to_dict(), **feature_overrides}, "features")
    scenes = stages.sources[z]
    planted = torch.tensor([theta_pz, theta_fz], dtype=torch.float64)
    theta_star = torch.cat([stages.rewards["baseline"].reward.theta, planted])
    star = LinearReward(theta_star, FEATURE_NAMES, config, fit_normaliser(scenes["train"], config))
    planner = build(PlannerConfig, {**cfg["planner"], **planner_overrides}, "planner")
    generator = torch.Generator().manual_seed(seed)
    drawn, counts = {}, {}
    for split in ("train", "test"):
        drawn[split], counts[split] = laplace_demonstrations(
            scenes[split], star, planner, generator
        )
    lap("draws")
    # theta*'s normaliser, not one refitted on the draws: the learned weights are then in
    # theta*'s units and can be compared with it.
    normaliser = star.normaliser
    irl_config = irl_section(cfg)
    # The placebo reads the same z series shuffled across neighbours and scenarios (or within
    # strata of slot, speed, gap and period): it has the aware reward's flexibility without its
    # information (the paper's caveat).
    rng = placebo_rng(seed, "well_specified", z)
    placebo_scenes = {split: replace(d, z=placebo_z(d, placebo, rng)) for split, d in drawn.items()}
    aware = f"z_{z}"
    models = (
        ("baseline", BASELINE_FEATURES, drawn),
        (aware, FEATURE_NAMES, drawn),
        ("placebo", FEATURE_NAMES, placebo_scenes),
    )
    fits, mee, boots = {}, {}, {}
    features_of = {name: features for name, features, _ in models}
    for name, features, sets in models:
        fitted = {k: (features_of[k], fit.to_dict()) for k, fit in fits.items()}
        result, G, Hs = _fit(
            sets["train"], features, config, normaliser, irl_config, estimator, planner, fitted
        )
        if result.status in ("unbounded_in_scale", "no_demonstrations"):
            raise DataError(f"IRL for {name} on the drawn demonstrations: {result.message}")
        reward = LinearReward(result.theta_tensor(), features, config, normaliser)
        fits[name] = result
        boot = _bootstrap(result, G, Hs, resamples, seed, bootstrap, irl_config)
        del G, Hs
        lap("fits")
        out = plan(sets["test"], reward, planner)
        mee[name] = mean_euclidean_error(out.states, sets["test"].ego_states)
        lap("plans")
        thetas = torch.as_tensor(boot.theta_array(), dtype=torch.float64)
        boots[name] = mee_under_weights(
            sets["test"], reward, thetas, planner, fitted=out.actions, plans=plans
        )
        lap("two_stage")
    comparisons = {
        reference: {
            "paired": paired_statistics(mee[reference], mee[aware], seed=seed),
            "two_stage": two_stage_intervals(
                boots[reference] - boots[aware], mee[reference] - mee[aware], seed=seed
            ),
        }
        for reference in ("baseline", "placebo")
    }
    effect = bool(theta_pz or theta_fz)
    found, absent = effect_of_z(
        comparisons["baseline"]["two_stage"][statistic]["ci_low"],
        comparisons["placebo"]["two_stage"][statistic]["ci_low"],
    )
    passed = found if effect else absent
    numbers = {
        "z": z,
        "c_p": config.c_p,
        "c_f": config.c_f,
        "z_shrink": config.z_shrink,
        "z_features": config.z_features,
        "placebo": placebo,
        "estimator": estimator,
        "bootstrap": bootstrap,
        "plans": plans,
        "grad_tol": planner.grad_tol,
        "grad_test": planner.grad_test,
        "statistic": statistic,
        "theta_star": theta_star.tolist(),
        "theta": {name: list(fit.theta) for name, fit in fits.items()},
        "fit_status": {name: fit.status for name, fit in fits.items()},
        "mee": {name: float(values.mean()) for name, values in mee.items()},
        "aware": aware,
        "comparisons": comparisons,
        "counts": counts,
        "seconds": seconds,
    }
    return passed, _report(numbers, effect, passed), numbers


def _report(numbers: dict[str, Any], effect: bool, passed: bool) -> str:
    def weights(values) -> str:
        return ", ".join(f"{v:.3g}" for v in values)

    z, statistic, aware = numbers["z"], numbers["statistic"], numbers["aware"]
    lines = [
        f"### Well-specified known-answer check (z: {z}, c_p = {numbers['c_p']:.3g}, "
        f"c_f = {numbers['c_f']:.3g}, z_shrink {numbers['z_shrink']}, z_features "
        f"{numbers['z_features']}, placebo {numbers['placebo']}, estimator "
        f"{numbers['estimator']}, {numbers['bootstrap']} bootstrap, {numbers['plans']} two-stage "
        f"plans, planner grad_tol {numbers['grad_tol']:.0e} ({numbers['grad_test']} test); drawn "
        "test lane changes)",
        "",
        f"- theta* ({', '.join(FEATURE_NAMES)}): {weights(numbers['theta_star'])}",
    ]
    for name, theta in numbers["theta"].items():
        lines.append(f"- learned theta_{name}: {weights(theta)}; MEE {numbers['mee'][name]:.4f} m")
    for reference, c in numbers["comparisons"].items():
        p = c["paired"]
        lines.append(
            f"- MEE_{reference} - MEE_{aware} (n = {p['n']}), weights fixed: mean "
            f"{p['mean_diff']:+.4f} m [{p['ci_low']:+.4f}, {p['ci_high']:+.4f}], Wilcoxon "
            f"p = {p['wilcoxon_p']:.2g}"
        )
        for name, j in c["two_stage"].items():
            lines.append(
                f"  - {name} {j['point']:+.4f} m, two-stage [{j['ci_low']:+.4f}, "
                f"{j['ci_high']:+.4f}], above 0 in {100 * j['share_positive']:.0f} % of "
                f"{j['n_resamples']} joint resamples"
            )
    for split, c in numbers["counts"].items():
        lines.append(
            f"- {split}: {c['kept']} of {c['scenarios']} scenarios kept ({c['not_converged']} "
            f"plans not converged, {c['not_strict_maxima']} not strict maxima; "
            f"{c['redrawn']} draws redrawn)"
        )
    where = {
        r: position(c["two_stage"][statistic]["ci_low"], c["two_stage"][statistic]["ci_high"])
        for r, c in numbers["comparisons"].items()
    }
    want = (
        f"{aware} beats baseline and placebo: both {statistic} two-stage intervals above 0"
        if effect
        else f"{aware} does not beat the placebo: that {statistic} two-stage interval not above 0"
    )
    verdict = "PASSED" if passed else "FAILED"
    lines += [
        "",
        f"- vs baseline the interval {where['baseline']}; vs placebo it {where['placebo']}.",
        f"- check ({want}): {verdict}.",
        "",
    ]
    return "\n".join(lines)


def feature_overrides_of(options: Any) -> dict[str, Any]:
    """The feature overrides an options object sets: its c_p, c_f, z_shrink, z_features not None."""
    return {
        key: getattr(options, key)
        for key in ("c_p", "c_f", "z_shrink", "z_features")
        if getattr(options, key) is not None
    }


def well_specified_check(options: WellSpecifiedConfig) -> int:
    """Run the check the command line asks for; its exit status (0 passed, 1 failed, 2 bad
    input: see :func:`unpred.experiments.known_answer.run_check`)."""
    feature_overrides = feature_overrides_of(options)

    def run() -> tuple[bool, str]:
        passed, text, _ = check(
            Path(options.run_dir),
            options.theta_pz,
            options.theta_fz,
            options.resamples,
            options.seed,
            z=options.z,
            statistic=options.statistic,
            feature_overrides=feature_overrides,
            placebo=options.placebo,
            estimator=options.estimator,
            bootstrap=options.bootstrap,
            plans=options.plans,
            grad_tol=options.grad_tol,
            grad_test=options.grad_test,
        )
        return passed, text

    return run_check(run, None if options.out is None else Path(options.out))


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    """The command: exits 0 when the check passes, 1 when it fails, 2 on bad input."""
    options = build(WellSpecifiedConfig, to_plain(cfg), CONFIG_NAME)
    torch.set_num_threads(1)
    sys.exit(well_specified_check(options))


if __name__ == "__main__":
    sys.exit(run_app(main))
