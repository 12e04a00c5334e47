"""The pipeline's stages (docs/method/pipeline.md): data -> predictor -> z -> IRL -> plans.

Each function takes the resolved run config (a plain dict), does its work or reuses what the
run folder already holds (:mod:`unpred.pipeline.cache`), and returns what the next stage
needs together with its fingerprint. Run-folder layout::

    run_dir/
      predictor/          checkpoints, TensorBoard of training, evaluation.json
      z/                  scenarios-{split}.pt: scenario batches with z filled in;
                          sigma/scenarios-{split}.pt: the same with the sigma measure;
                          before_start/scenarios-{split}.pt: with the before-start window
      irl/                {model}.json: theta, feature config, normaliser, IRL result;
                          {model}-bootstrap.json: the bootstrap of theta (irl_bootstrap)
      plans/              {model}-{split}.pt: planned states/actions of one model
                          {model}-{split}-resampled.pt: MEE under its bootstrap weights
      tensorboard/        IRL and evaluation scalars, figures, hparams
      results/            tables, paired comparisons, weights, zig-zag (unpred.pipeline.reports),
                          two-stage intervals (unpred.experiments.two_stage)
      transfer/           another dataset's z, plans and tables (unpred.experiments.transfer)
      metrics.json        headline numbers (what sweeps aggregate)
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from unpred.data.prepare import PreparedData, prepare
from unpred.data.scenarios import ScenarioBatch
from unpred.data.splits import SPLITS
from unpred.irl.estimator import (
    DEMONSTRATION,
    EstimatorConfig,
    fingerprint_settings,
    fit_reward,
    result_from_dict,
)
from unpred.irl.uncertainty import (
    ACCEPTED_STATUSES,
    bootstrap_theta,
    linearised_bootstrap,
    linearised_bootstrap_scores,
    used_demonstrations,
)
from unpred.pipeline.cache import read_json_artefact, record, write_json_artefact
from unpred.pipeline.models import RewardConfig, model_specs
from unpred.planning.planner import PlannerConfig, plan
from unpred.predictor.checkpoint import load_predictor
from unpred.predictor.samples import TrackIndex
from unpred.predictor.training import train_or_load_predictor
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import FeatureConfig, FeatureNormaliser, compute_features
from unpred.reward.linear import LinearReward
from unpred.unpredictability.measure import MEASURES, ZConfig, compute_z_measures
from unpred.unpredictability.sources import (
    LABELS,
    OBSERVED,
    PREDICTOR_VARIANTS,
    erratic_labels,
    labelled_z,
    placebo_rng,
    placebo_z,
)
from unpred.utils.artefacts import (
    file_digest,
    fingerprint,
    load_tensors,
    save_tensors,
    stored_fingerprint,
)
from unpred.utils.devices import resolve_device
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger("unpred.pipeline")


def torch_device(cfg: dict[str, Any]) -> torch.device:
    """The device of the numerical core (IRL derivatives, planner) from ``cfg['device']``."""
    return resolve_device(cfg.get("device", "cpu"), "device")


# --- data ----------------------------------------------------------------------------------


def data_stage(cfg: dict[str, Any]) -> PreparedData:
    cache_dir = Path(cfg["paths"]["data_dir"]) / "prepared" / str(cfg["data"]["name"])
    prepared = prepare(cfg["data"], cfg["preprocess"], cache_dir)
    record("data", "reused" if prepared.reused else "computed", prepared.out_dir)
    return prepared


# --- predictor -----------------------------------------------------------------------------


def predictor_stage(cfg: dict[str, Any], prepared: PreparedData, run_dir: Path) -> Path:

    checkpoint = train_or_load_predictor(cfg, prepared.load_tracks(), run_dir)
    record("predictor", "checkpoint", checkpoint)
    return checkpoint


# --- unpredictability ----------------------------------------------------------------------

# Settings that change how z is computed but not its value.
_Z_RUNTIME_KEYS = ("batch_size", "device", "num_threads")


@dataclass
class ScenarioSets:
    """The scenario batches of every split, with z, and the fingerprint they carry."""

    splits: dict[str, ScenarioBatch]
    fingerprint: str

    def __getitem__(self, split: str) -> ScenarioBatch:
        return self.splits[split]


@dataclass(frozen=True)
class _ZTarget:
    """Where one z source's scenarios live and the options and fingerprint they come from."""

    config: ZConfig
    out_dir: Path
    fingerprint: str
    label: str

    @property
    def paths(self) -> dict[str, Path]:
        return {split: self.out_dir / f"scenarios-{split}.pt" for split in SPLITS}

    def stored(self) -> bool:
        return all(stored_fingerprint(p) == self.fingerprint for p in self.paths.values())


def _z_target(
    cfg: dict[str, Any],
    prepared: PreparedData,
    checkpoint: Path,
    run_dir: Path,
    variant: str | None,
) -> _ZTarget:
    config = build(ZConfig, cfg["predictor"]["z"], "predictor.z")
    out_dir = run_dir / "z"
    if variant is not None:
        changed = replace(config, **PREDICTOR_VARIANTS[variant])
        if changed != config:
            config, out_dir = changed, out_dir / variant
    fp = fingerprint(
        {k: v for k, v in asdict(config).items() if k not in _Z_RUNTIME_KEYS},
        parents=[prepared.fingerprint, file_digest(checkpoint)],
    )
    label = "z" if out_dir == run_dir / "z" else f"z/{out_dir.name}"
    return _ZTarget(config, out_dir, fp, label)


def z_stage(
    cfg: dict[str, Any],
    prepared: PreparedData,
    checkpoint: Path,
    run_dir: Path,
    variant: str | None = None,
) -> ScenarioSets:
    """Scenarios of every split with the unpredictability z of each neighbour at each step.

    ``variant`` (a key of ``PREDICTOR_VARIANTS``: the sigma or before-start source) replaces
    some ``predictor.z`` options; its scenarios are kept in ``z/<variant>/``.
    """
    return z_stages(cfg, prepared, checkpoint, run_dir, (variant,))[variant]


def z_stages(
    cfg: dict[str, Any],
    prepared: PreparedData,
    checkpoint: Path,
    run_dir: Path,
    variants: tuple[str | None, ...],
) -> dict[str | None, ScenarioSets]:
    """:func:`z_stage` of each of ``variants`` (``None``: the observed z). Variants that
    differ only in ``measure`` and are not stored yet come from one pass of the predictor
    (:func:`~unpred.unpredictability.measure.compute_z_measures`)."""
    targets = {v: _z_target(cfg, prepared, checkpoint, run_dir, v) for v in variants}
    # A variant whose options are the run's own (e.g. predictor.z.measure=sigma) is the
    # observed z: computed and stored once, returned for both.
    same_as = {v: next(w for w in targets if targets[w] == t) for v, t in targets.items()}
    targets = {v: t for v, t in targets.items() if same_as[v] == v}
    out: dict[str | None, ScenarioSets] = {}
    # Targets to compute, grouped by their options other than the measure.
    groups: dict[ZConfig, list[str | None]] = {}
    for variant, target in targets.items():
        if target.stored():
            record(target.label, "reused", target.out_dir)
            out[variant] = ScenarioSets(
                {s: ScenarioBatch.load(p, target.fingerprint)[0] for s, p in target.paths.items()},
                target.fingerprint,
            )
        else:
            groups.setdefault(replace(target.config, measure=MEASURES[0]), []).append(variant)
    if not groups:
        return {v: out[same_as[v]] for v in same_as}
    smoothing_s = float(cfg["preprocess"]["smoothing_s"])
    index = TrackIndex(prepared.load_tracks())
    for shared, members in groups.items():
        model = load_predictor(checkpoint, map_location=shared.torch_device())
        measures = tuple(dict.fromkeys(targets[v].config.measure for v in members))
        splits: dict[str | None, dict[str, ScenarioBatch]] = {v: {} for v in members}
        reports: dict[str | None, dict[str, Any]] = {v: {} for v in members}
        labels = ", ".join(targets[v].label for v in members)
        for split in tqdm(SPLITS, desc=f"unpredictability {labels}", leave=False):
            scenes = prepared.load_scenarios(split)
            by_measure = (
                compute_z_measures(model, index, scenes, shared, measures, smoothing_s=smoothing_s)
                if len(scenes)
                else {}
            )
            for variant in members:
                target = targets[variant]
                with_z = scenes
                if len(scenes):
                    z, reports[variant][split] = by_measure[target.config.measure]
                    with_z = scenes.with_z(z)
                    log.info("%s on %s: %s", target.label, split, reports[variant][split])
                with_z.save(target.paths[split], target.fingerprint)
                splits[variant][split] = with_z
        for variant in members:
            target = targets[variant]
            # Queries, de-duplication and the neighbours without a full history (z = 0).
            write_json_artefact(
                target.out_dir / "report.json", target.fingerprint, {"splits": reports[variant]}
            )
            record(target.label, "computed", target.out_dir)
            out[variant] = ScenarioSets(splits[variant], target.fingerprint)
    return {v: out[same_as[v]] for v in same_as}


def scenario_sources(
    cfg: dict[str, Any],
    prepared: PreparedData,
    checkpoint: Path,
    run_dir: Path,
    sources: list[str] | tuple[str, ...],
) -> dict[str, ScenarioSets]:
    """The scenarios of every split for each z source in ``sources``
    (unpred.unpredictability.sources).

    ``observed``, ``sigma`` and ``before_start`` come from the predictor (stored in the run
    folder); ``labels``
    from the synthetic world's erratic labels (``reward.label_z_m``); the placebos are seeded
    transforms of the observed z, recomputed on the fly (they cost
    milliseconds) and fingerprinted by the observed z and the seed.
    """
    variants = (None, *(s for s in dict.fromkeys(sources) if s in PREDICTOR_VARIANTS))
    from_predictor = z_stages(cfg, prepared, checkpoint, run_dir, variants)
    observed = from_predictor.pop(None)
    out = {OBSERVED: observed, **from_predictor}
    for source in dict.fromkeys(sources):
        if source in out:
            continue
        if source == LABELS:
            value = build(RewardConfig, cfg["reward"], "reward").label_z_m
            erratic = erratic_labels(cfg["data"]["root"], cfg["data"]["periods"])
            zs = {split: labelled_z(s, erratic, value) for split, s in observed.splits.items()}
            out[source] = _derived(observed, {"z": source, "value": value}, zs)
            continue
        seed = int(cfg["seed"])
        zs = {
            split: placebo_z(s, source, placebo_rng(seed, split, source))
            for split, s in observed.splits.items()
        }
        out[source] = _derived(observed, {"z": source, "seed": seed}, zs)
    return out


def _derived(
    observed: ScenarioSets, params: dict[str, Any], zs: dict[str, torch.Tensor]
) -> ScenarioSets:
    """``observed`` with the z (N, M, K+1) of ``zs`` per split, fingerprinted by ``params``."""
    splits = {split: s.with_z(zs[split]) for split, s in observed.splits.items()}
    return ScenarioSets(splits, fingerprint(params, parents=[observed.fingerprint]))


# --- IRL -----------------------------------------------------------------------------------


BOOTSTRAP_METHODS = ("linearised", "refit")


@dataclass(frozen=True)
class IRLBootstrapConfig:
    """The bootstrap of theta over the demonstrations (``irl_bootstrap``): results/weights.md.

    - method: ``linearised``, one Newton step per resample (seconds in all), or ``refit``, a
      full IRL fit per resample (about 1 min each at p = 7 on one CPU thread)
    - resamples: 0 gives the observed-information (Wald) intervals only
    - confidence: of the intervals
    """

    method: str = "linearised"
    resamples: int = 2000
    confidence: float = 0.95

    def __post_init__(self) -> None:
        if self.method not in BOOTSTRAP_METHODS:
            raise ConfigError(
                f"irl_bootstrap.method={self.method!r}; expected one of {BOOTSTRAP_METHODS}"
            )
        if self.resamples < 0:
            raise ConfigError(f"irl_bootstrap.resamples must be >= 0, got {self.resamples}")
        if not 0.0 < self.confidence < 1.0:
            raise ConfigError(f"irl_bootstrap.confidence must be in (0, 1), got {self.confidence}")


@dataclass
class FittedReward:
    """A learned reward and where it came from."""

    name: str
    reward: LinearReward
    result: dict[str, Any]
    fingerprint: str
    bootstrap: dict[str, Any] | None = None  # BootstrapResult.to_dict() of theta


def irl_section(cfg: dict[str, Any]) -> EstimatorConfig:
    """The ``irl`` section: the paper's fit, ``irl.method`` and ``irl.optimum``."""
    values = {k: v for k, v in (cfg.get("irl") or {}).items() if k != "_target_"}
    return build(EstimatorConfig, values, "irl")


def feature_config(cfg: dict[str, Any]) -> FeatureConfig:
    return build(FeatureConfig, cfg["features"], "features")


def fit_normaliser(train: ScenarioBatch, config: FeatureConfig) -> FeatureNormaliser:
    """Min-max over all steps of the training demonstrations (docs/method/features.md), all seven
    features."""
    states = rollout(train.ego_states[:, 0], train.ego_actions)
    return FeatureNormaliser.fit(compute_features(states, train.ego_actions, train, config))


def irl_stage(
    cfg: dict[str, Any], sources: dict[str, ScenarioSets], run_dir: Path, writer=None
) -> dict[str, FittedReward]:
    """theta of every reward model of ``cfg['reward']['models']``, learned on the train split.

    ``sources``: the scenarios of each z source the models read (:func:`scenario_sources`).
    Each source gets its own feature normaliser (phi_pz / phi_fz depend on z).
    """

    device = torch_device(cfg)
    config = feature_config(cfg)
    if len(sources[OBSERVED]["train"]) == 0:
        raise ConfigError("no training lane changes: nothing to learn a reward from")
    fitted: dict[str, FittedReward] = {}
    normalisers: dict[str, FeatureNormaliser] = {}
    estimator = irl_section(cfg)
    planner = build(PlannerConfig, cfg["planner"], "planner")
    specs = model_specs(cfg)
    for name, spec in specs.items():
        features, scenes = spec.features, sources[spec.scenes_source]
        train = scenes["train"]
        settings = fingerprint_settings(estimator, spec.estimator)
        if spec.estimator != DEMONSTRATION:
            settings["planner"] = asdict(planner)  # the optimum fit plans
        fp = fingerprint(
            {"features": config.to_dict(), "model": features, **settings},
            parents=[scenes.fingerprint],
        )
        path = run_dir / "irl" / f"{name}.json"
        cached = read_json_artefact(path, fp)
        if cached is not None:
            record(f"irl/{name}", "reused", path)
            reward = LinearReward.from_dict(cached["reward"])
            fitted[name] = FittedReward(name, reward, cached["result"], fp)
            fitted[name].bootstrap = _bootstrap(cfg, fitted[name], train, run_dir)
            continue
        if spec.scenes_source not in normalisers:
            normalisers[spec.scenes_source] = fit_normaliser(train, config)
        normaliser = normalisers[spec.scenes_source]
        demos = train.to(device)
        G, Hs = feature_derivatives(demos, demos.ego_actions, config, normaliser, features)
        bar = tqdm(desc=f"IRL {name}", unit="it", leave=False)

        def on_iteration(
            method: str, entry: dict[str, Any], name=name, bar=bar, features=features
        ) -> None:
            bar.update(1)
            if writer is not None:
                # The paper's fit keeps its tags; the fit at the optimum that follows it gets
                # its own, since both count iterations from 0.
                tag = f"irl/{name}" if method == DEMONSTRATION else f"irl/{name}/{method}"
                step = int(entry["iteration"])
                writer.add_scalar(f"{tag}/log_likelihood", entry["log_likelihood"], step)
                for feature, value in zip(features, entry["theta"], strict=True):
                    writer.add_scalar(f"{tag}/theta/{feature}", value, step)

        result = fit_reward(
            G, Hs, demos, features, config, normaliser, estimator, spec.estimator, planner,
            on_iteration, {k: (specs[k].features, v.result) for k, v in fitted.items()},
        )  # fmt: skip
        bar.close()
        log.info("IRL %s (%s): %s; theta = %s", name, result.method, result.message, result.theta)
        if result.status in ("unbounded_in_scale", "no_demonstrations"):
            raise ConfigError(f"IRL for reward {name!r} failed: {result.message}")
        reward = LinearReward(result.theta_tensor(), features, config, normaliser)
        write_json_artefact(path, fp, {"reward": reward.to_dict(), "result": result.to_dict()})
        record(f"irl/{name}", "computed", path)
        fitted[name] = FittedReward(name, reward, result.to_dict(), fp)
        fitted[name].bootstrap = _bootstrap(cfg, fitted[name], train, run_dir, (G, Hs))
        del G, Hs
    return fitted


def _bootstrap(
    cfg: dict[str, Any],
    fitted: FittedReward,
    train: ScenarioBatch,
    run_dir: Path,
    derivatives: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> dict[str, Any] | None:
    """The bootstrap of theta over the demonstrations (``irl_bootstrap``), cached on its own.

    Its settings do not enter the IRL fingerprint, so changing them reruns the bootstrap only
    (recomputing the derivatives when the IRL itself was reused).
    """

    options = build(IRLBootstrapConfig, cfg.get("irl_bootstrap"), "irl_bootstrap")
    if options.resamples == 0 or fitted.result["status"] not in ACCEPTED_STATUSES:
        return None
    fp = fingerprint(
        {"bootstrap": asdict(options), "seed": int(cfg["seed"])}, parents=[fitted.fingerprint]
    )
    path = run_dir / "irl" / f"{fitted.name}-bootstrap.json"
    cached = read_json_artefact(path, fp)
    if cached is not None:
        record(f"irl/{fitted.name}/bootstrap", "reused", path)
        return cached["bootstrap"]
    result = result_from_dict(fitted.result)
    common = dict(
        n_resamples=options.resamples, seed=int(cfg["seed"]), confidence=options.confidence
    )
    if result.method != DEMONSTRATION:
        # The fit at the optimum: one Fisher-scoring step per resample from its own scores,
        # whatever irl_bootstrap.method says (a refit would replan every scenario per resample).
        boot = linearised_bootstrap_scores(result.scores, result, **common)
    else:
        if derivatives is None:
            demos = train.to(torch_device(cfg))
            reward = fitted.reward
            derivatives = feature_derivatives(
                demos, demos.ego_actions, reward.config, reward.normaliser, reward.features
            )
        G, Hs = derivatives
        if options.method == "linearised":
            boot = linearised_bootstrap(G, Hs, result, **common)
        else:
            G, Hs = used_demonstrations(G, Hs, result)
            irl_config = irl_section(cfg).paper()
            boot = bootstrap_theta(G, Hs, irl_config, result.feature_names, result.theta, **common)
    out = boot.to_dict()
    write_json_artefact(path, fp, {"bootstrap": out})
    record(f"irl/{fitted.name}/bootstrap", "computed", path)
    return out


# --- plans ---------------------------------------------------------------------------------


@dataclass
class Plans:
    """Planned trajectories of every model on one split: states (N, K+1, 3), actions (N, K, 2)."""

    states: dict[str, torch.Tensor]
    actions: dict[str, torch.Tensor]
    converged: dict[str, torch.Tensor]


def plan_stage(
    cfg: dict[str, Any],
    sources: dict[str, ScenarioSets],
    rewards: dict[str, FittedReward],
    split: str,
    run_dir: Path,
) -> Plans:
    """The optimal trajectory of every scenario of ``split`` under every learned reward.

    Each model plans on the scenarios of its own z source and is cached on its own, so adding
    a control model leaves the other plans in place.
    """
    specs = model_specs(cfg)
    plans = Plans(states={}, actions={}, converged={})
    for name, fitted in rewards.items():
        scenes = sources[specs[name].scenes_source]
        tensors = _model_plans(cfg, scenes, fitted, split, run_dir)
        plans.states[name] = tensors["states"]
        plans.actions[name] = tensors["actions"]
        plans.converged[name] = tensors["converged"]
    return plans


def _model_plans(
    cfg: dict[str, Any], scenes: ScenarioSets, fitted: FittedReward, split: str, run_dir: Path
) -> dict[str, torch.Tensor]:
    """states (N, K+1, 3), actions (N, K, 2), converged (N,) of one model on one split."""

    planner = build(PlannerConfig, cfg["planner"], "planner")
    fp = fingerprint(
        {"planner": asdict(planner), "split": split},
        parents=[scenes.fingerprint, fitted.fingerprint],
    )
    path = run_dir / "plans" / f"{fitted.name}-{split}.pt"
    label = f"plans/{fitted.name}/{split}"
    if stored_fingerprint(path) == fp:
        tensors, _, _ = load_tensors(path, fp)
        record(label, "reused", path)
        return tensors
    batch = scenes[split].to(torch_device(cfg))
    if len(batch):
        # theta and the normaliser follow the actions' device inside the reward.
        out = plan(batch, fitted.reward, planner)
        n_bad = int((~out.converged).sum())
        if n_bad:
            log.warning(
                "%s on %s: %d of %d plans did not converge", fitted.name, split, n_bad, len(batch)
            )
        tensors = {"states": out.states, "actions": out.actions, "converged": out.converged}
    else:
        k = batch.horizon
        tensors = {
            "states": torch.zeros(0, k + 1, 3, dtype=torch.float64),
            "actions": torch.zeros(0, k, 2, dtype=torch.float64),
            "converged": torch.zeros(0, dtype=torch.bool),
        }
    tensors = {k: v.cpu() for k, v in tensors.items()}
    save_tensors(path, tensors, {"model": fitted.name}, fp)
    record(label, "computed", path)
    return tensors
