"""The pipeline as users run it: train.py and evaluate.py end to end on a tiny world.

One training run in a module-scoped folder feeds the tests of evaluation, reuse, staleness and
the command line; the kill-and-rerun test and the sweep use their own folders.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml
from app_helpers import SWEPT
from hydra import compose, initialize_config_dir

from unpred.jobs import evaluate_job, train_job
from unpred.pipeline import cache
from unpred.pipeline.stages import data_stage, predictor_stage, scenario_sources
from unpred.utils.cli import CONF_DIR, to_plain

REPO = Path(__file__).resolve().parent.parent

PAPER_MODELS_ONLY = (
    "~reward.models.placebo_shuffled",
    "~reward.models.placebo_stratified",
    "~reward.models.unpredictability_before_start",
    "~reward.models.placebo_noise",
    "~reward.models.sigma",
    "irl_bootstrap.resamples=0",
)
"""Overrides for the tests of reruns, launchers and sweepers: the paper's two rewards only, no
bootstrap of theta (the controls and intervals are tested on the shared run)."""


def train_config(run_dir: Path, data_dir: Path, *overrides: str) -> dict:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                "experiment=tiny",
                f"run_dir={run_dir}",
                f"paths.data_dir={data_dir}",
                *overrides,
            ],
        )
    return to_plain(cfg)


def eval_config(run_dir: Path, *overrides: str) -> dict:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "evaluate",
            overrides=[
                f"run_dir={run_dir}",
                "figures.scenarios=1",
                "two_stage.resamples=10",
                "two_stage.comparisons=[[baseline,unpredictability],[placebo_shuffled,unpredictability]]",
                *overrides,
            ],
        )
    return to_plain(cfg)


def stage_actions() -> dict[str, str]:
    return {stage: action for stage, action, _, _ in cache.STAGE_LOG}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    run_dir, data_dir = root / "run", root / "data"
    cache.STAGE_LOG.clear()
    objective = train_job(train_config(run_dir, data_dir))
    return run_dir, data_dir, objective


def test_train_writes_rewards_metrics_and_returns_the_objective(trained):
    run_dir, _, objective = trained
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert objective == pytest.approx(metrics["train/mee_wplus"])
    assert metrics["train/mee_w"] > 0 and metrics["train/trajectories"] > 0
    for model, p, start in (("baseline", 5, ""), ("unpredictability", 7, "baseline")):
        stored = json.loads((run_dir / "irl" / f"{model}.json").read_text())
        assert len(stored["reward"]["theta"]) == p and min(stored["reward"]["theta"]) >= 0
        assert stored["result"]["started_from"] == start  # irl.warm_start=nested
    weights = (run_dir / "results" / "weights.md").read_text()
    assert "phi_pz" in weights and "Wald" in weights and "bootstrap" in weights.lower()
    boot = json.loads((run_dir / "irl" / "unpredictability-bootstrap.json").read_text())
    assert boot["fingerprint"] and boot["bootstrap"]["method"] == "linearised"
    assert any((run_dir / "tensorboard").iterdir())
    assert (run_dir / "predictor" / "evaluation.json").is_file()
    z_report = json.loads((run_dir / "z" / "report.json").read_text())["splits"]["train"]
    assert (
        0
        < z_report["computed"]
        <= z_report["computed"] + z_report["no_history"]
        <= z_report["queries"]
    )


def test_evaluate_writes_tables_figures_and_test_metrics(trained):
    run_dir, _, _ = trained
    metrics = evaluate_job(eval_config(run_dir))
    assert "test/mee_w" in metrics and "train/mee_w" in metrics
    for split in ("train", "test"):
        table = (run_dir / "results" / f"table_{split}.md").read_text()
        assert "weighted average" in table and "MEE" in table
        assert (run_dir / "results" / f"table_{split}.csv").is_file()
        for control in ("placebo_shuffled", "placebo_noise", "sigma"):
            assert f"MEE ({control})" in table
        paired = (run_dir / "results" / f"paired_{split}.md").read_text()
        assert "| pooled |" in paired and "Wilcoxon" in paired
        assert "MEE_placebo_shuffled - MEE_unpredictability" in paired
        assert "Options: irl.method=demonstration" in paired and "Options: irl.method" in table
        assert re.search(r"- unpredictability (beats|does not differ)", paired)
    assert metrics["test/diff_ci_low"] <= metrics["test/diff_mean"] <= metrics["test/diff_ci_high"]
    vs = "test/placebo_noise_vs_unpredictability"
    assert metrics[f"{vs}/diff_ci_low"] <= metrics[f"{vs}/diff_ci_high"]
    assert {"test/mee/sigma", "test/mee/placebo_shuffled"} <= set(metrics)
    for pair in ("baseline_vs_unpredictability", "placebo_shuffled_vs_unpredictability"):
        stem = f"test/two_stage/{pair}"
        assert metrics[f"{stem}/ci_low"] <= metrics[f"{stem}/ci_high"]
        assert metrics[f"{stem}/n_resamples"] == 10 and 0 <= metrics[f"{stem}/share_positive"] <= 1
        median = f"test/two_stage_median/{pair}"
        assert metrics[f"{median}/ci_low"] <= metrics[f"{median}/ci_high"]
    two_stage = (run_dir / "results" / "two_stage_test.md").read_text()
    assert "over training and test resamples" in two_stage and "Not the paper's" in two_stage
    resampled = run_dir / "plans" / "unpredictability-test-resampled.pt"
    assert resampled.is_file() and not (run_dir / "results" / "two_stage_train.md").exists()
    figures = run_dir / "figures"
    assert list(figures.glob("snapshot_*.png")) and list(figures.glob("state_bands_*.png"))
    assert list(figures.glob("*.gif")) and (figures / "zigzag.png").is_file()
    zigzag = json.loads((run_dir / "results" / "zigzag.json").read_text())
    assert set(zigzag["min_distance"]) == {"baseline", "unpredictability"}
    assert zigzag["z_mean"]["woven"] != zigzag["z_mean"]["original"]


def test_two_stage_plans_continued_from_the_fitted_plans_or_cold(trained):
    # continued from the fitted plans (the default), the resampled plans reach the cold
    # plans' optima (the few that switch branch aside) with the same fits and points
    run_dir, _, _ = trained
    resampled = run_dir / "plans" / "unpredictability-test-resampled.pt"
    quick = ("zigzag.enabled=false", "figures.animate=false")
    if not resampled.is_file():
        evaluate_job(eval_config(run_dir, *quick))
    continued = torch.load(resampled, weights_only=False)["tensors"]["mee"]
    before = json.loads((run_dir / "metrics.json").read_text())
    cache.STAGE_LOG.clear()
    metrics = evaluate_job(eval_config(run_dir, "two_stage.plans=cold", *quick))
    actions = {(stage, action) for stage, action, _, _ in cache.STAGE_LOG}
    assert ("plans/unpredictability/test/resampled", "computed") in actions
    assert stage_actions()["plans/unpredictability/test"] == "reused"
    cold = torch.load(resampled, weights_only=False)["tensors"]["mee"]
    assert continued.shape == cold.shape and not torch.equal(continued, cold)
    assert (continued - cold).abs().median() < 1e-4
    stem = "test/two_stage_median/baseline_vs_unpredictability"
    assert metrics[f"{stem}/point"] == before[f"{stem}/point"]
    assert metrics[f"{stem}/ci_low"] == pytest.approx(before[f"{stem}/ci_low"], abs=0.02)


@pytest.mark.slow
def test_evaluate_on_another_dataset_with_the_runs_rewards(trained):
    run_dir, data_dir, _ = trained
    cache.STAGE_LOG.clear()
    overrides = [
        "transfer.data=synthetic",
        "+transfer.overrides.generator.seed=1",
        "+transfer.overrides.generator.duration_s=40",
        "zigzag.enabled=false",
        "figures.animate=false",
    ]
    metrics = evaluate_job(eval_config(run_dir, *overrides))
    actions = stage_actions()
    assert actions["irl/unpredictability"] == "reused"  # theta comes from the run, not refit
    (out,) = (run_dir / "transfer").glob("synthetic-*")
    table = (out / "results" / "table_test.md").read_text()
    assert "rewards learned on synthetic" in table and "weighted average" in table
    assert (out / "results" / "paired_test.md").is_file()
    key = f"transfer/{out.name}/test/mee_w"
    assert metrics[key] > 0 and metrics[key] != metrics["test/mee_w"]
    assert (data_dir / "synthetic" / "seed1_effectTrue" / "trajectories-t0.txt").is_file()


@pytest.mark.slow
def test_well_specified_check_on_the_runs_own_predictor_z(trained):
    # The whole pipeline but the drivers: draws around the plans of a z-aware reward on the
    # predictor's z. On the tiny world only the mechanics are checked (both statistics, the
    # learned weights in theta*'s units); the README gives the full-size numbers.
    from unpred.experiments.well_specified import check
    from unpred.utils.errors import DataError

    run_dir, _, _ = trained
    passed, text, numbers = check(run_dir, theta_pz=3.0, resamples=3, z="observed")
    assert isinstance(passed, bool) and "z: observed" in text and "vs placebo" in text
    assert set(numbers["comparisons"]) == {"baseline", "placebo"}
    for comparison in numbers["comparisons"].values():
        assert set(comparison["two_stage"]) == {"mean", "median"}
        assert comparison["two_stage"]["median"]["n_resamples"] == 3
    theta = numbers["theta"]
    assert [len(theta[m]) for m in ("baseline", "z_observed", "placebo")] == [5, 7, 7]
    assert numbers["theta_star"][5:] == [3.0, 0.0]
    assert all(w >= 0 for values in theta.values() for w in values)
    assert theta["placebo"] != theta["z_observed"]  # the shuffled z is another feature
    _, text, refit = check(run_dir, theta_pz=3.0, resamples=2, z="observed", bootstrap="refit")
    assert "refit bootstrap" in text and refit["bootstrap"] == "refit"
    assert refit["comparisons"]["baseline"]["two_stage"]["median"]["n_resamples"] == 2
    assert refit["theta"] == theta  # the same draws and fits; only the resampled weights differ
    assert "continued two-stage plans" in text  # the default
    assert set(refit["seconds"]) == {"draws", "fits", "plans", "two_stage"}
    with pytest.raises(DataError, match="plans 'warm'"):
        check(run_dir, z="observed", resamples=2, plans="warm")
    with pytest.raises(DataError, match="no 'labels' z source"):
        check(run_dir, z="labels", resamples=2)
    with pytest.raises(DataError, match=r"\['t_p'\] change the baseline features"):
        check(run_dir, z="observed", resamples=2, feature_overrides={"t_p": 2.0})


@pytest.mark.slow
def test_calibration_replicates_as_a_joblib_multirun_resume_and_report(trained, tmp_path):
    run_dir, _, _ = trained
    study = tmp_path / "study"
    args = [
        "-m",
        f"run_dir={run_dir}",
        f"out_dir={study}",
        "condition=planted,absent",
        "replicate=0",
        "resamples=3",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
    ]
    first = run_module("unpred.experiments.calibration", *args)
    assert first.returncode == 0, first.stderr[-2000:]
    records = sorted((study / "replicates").glob("*/*.json"))
    assert [p.name for p in records] == ["absent-000.json", "planted-000.json"]
    planted = json.loads(records[1].read_text())
    assert planted["theta_star"][5] == 3.0 and isinstance(planted["found"], bool)
    assert set(planted["seconds_by_part"]) == {"draws", "fits", "plans", "two_stage"}
    assert json.loads(records[0].read_text())["theta_star"][5] == 0.0
    stamps = [p.stat().st_mtime_ns for p in records]
    again = run_module("unpred.experiments.calibration", *args)  # resumes: nothing to redo
    assert again.returncode == 0 and [p.stat().st_mtime_ns for p in records] == stamps
    report = run_module("unpred.experiments.calibration_report", f"out_dir={study}")
    assert report.returncode == 0, report.stderr[-2000:]
    (row,) = json.loads((study / "report" / "calibration.json").read_text())
    assert row["n_planted"] == row["n_null"] == 1 and row["power"] in (0.0, 1.0)


def test_rerun_reuses_every_stage(trained):
    run_dir, data_dir, objective = trained
    cache.STAGE_LOG.clear()
    assert train_job(train_config(run_dir, data_dir)) == pytest.approx(objective)
    actions = stage_actions()
    assert actions["data"] == "reused" and actions["z"] == "reused"
    assert actions["irl/baseline"] == actions["irl/unpredictability"] == "reused"
    assert actions["z/sigma"] == "reused"
    for model in ("baseline", "unpredictability", "placebo_shuffled", "placebo_noise", "sigma"):
        assert actions[f"irl/{model}"] == "reused" and actions[f"plans/{model}/train"] == "reused"


def test_a_model_fitted_at_the_optimum_beside_the_papers(trained, tmp_path):
    """A model with estimator optimum (conf/reward/estimators.yaml): the fit starts from the
    paper's estimate on the same demonstrations, can only raise its own likelihood, gets its
    own bootstrap, and every table says which models it was used for."""
    run_dir, data_dir, _ = trained
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    cache.STAGE_LOG.clear()
    overrides = ("reward=estimators", "~reward.models.baseline_optimum")
    overrides += ("irl.optimum.extra_start=none", "irl.optimum.cold_check=false")
    train_job(train_config(copy, data_dir, *overrides))
    actions = stage_actions()
    assert actions["irl/unpredictability"] == "reused"  # irl.optimum is not its setting
    assert actions["irl/unpredictability_optimum"] == "computed"
    paper = json.loads((copy / "irl" / "unpredictability.json").read_text())["result"]
    ours = json.loads((copy / "irl" / "unpredictability_optimum.json").read_text())["result"]
    assert paper["method"] == "demonstration" and ours["method"] == "optimum"
    assert ours["start_fit"]["theta"] == pytest.approx(paper["theta"], rel=1e-6, abs=1e-9)
    first = next(e for e in ours["history"] if e["start"] == ours["starts"][0]["start"])
    assert ours["log_likelihood"] >= first["log_likelihood"] - 1e-9
    assert len(ours["scores"]) == ours["n_used"] > 0
    boot = json.loads((copy / "irl" / "unpredictability_optimum-bootstrap.json").read_text())
    assert boot["bootstrap"]["n_demonstrations"] == ours["n_used"]
    evaluate_job(
        eval_config(
            copy,
            "splits=[train]",
            "two_stage.splits=[]",
            "zigzag.enabled=false",
            "figures.scenarios=0",
            "figures.animate=false",
        )  # fmt: skip
    )
    weights = (copy / "results" / "weights.md").read_text()
    assert "unpredictability_optimum (fitted at the planner's optimum" in weights
    table = (copy / "results" / "table_train.md").read_text()
    assert "Fitted at the planner's optimum: unpredictability_optimum" in table
    assert "irl.method=demonstration" in table
    conf = json.loads((copy / "results" / "configuration.json").read_text())
    assert conf["estimators"]["unpredictability_optimum"] == "optimum"
    assert conf["estimators"]["baseline"] == "demonstration"
    metrics = json.loads((copy / "metrics.json").read_text())
    assert metrics["irl/unpredictability_optimum/estimator_optimum"] == 1.0
    assert metrics["irl/baseline/estimator_optimum"] == 0.0


@pytest.mark.slow
def test_changed_feature_setting_recomputes_only_irl_and_plans(trained):
    run_dir, data_dir, _ = trained
    cache.STAGE_LOG.clear()
    train_job(train_config(run_dir, data_dir, "features.t_p=1.5", *PAPER_MODELS_ONLY))
    actions = stage_actions()
    assert actions["data"] == "reused" and actions["z"] == "reused"
    assert actions["irl/baseline"] == "computed"
    assert actions["plans/baseline/train"] == "computed"
    # and back: the original setting is computed again, not confused with the new one
    cache.STAGE_LOG.clear()
    train_job(train_config(run_dir, data_dir, *PAPER_MODELS_ONLY))
    assert stage_actions()["irl/baseline"] == "computed"


def run_script(script: str, *args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, script, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        **kwargs,
    )


def run_module(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


@pytest.mark.slow
def test_killed_run_finishes_when_rerun(trained, tmp_path):
    _, data_dir, _ = trained
    run_dir = tmp_path / "killed"
    args = [
        "experiment=tiny",
        f"hydra.run.dir={run_dir}",
        f"paths.data_dir={data_dir}",
        *PAPER_MODELS_ONLY,
    ]
    process = subprocess.Popen(
        [sys.executable, "train.py", *args],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    deadline = time.time() + 300
    while not (run_dir / "irl" / "baseline.json").exists() and process.poll() is None:
        assert time.time() < deadline, "the run never reached the IRL stage"
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (run_dir / "metrics.json").exists(), "killed too late to test anything"
    result = run_script("train.py", *args)
    assert result.returncode == 0, result.stderr[-2000:]
    assert re.search(r"irl/baseline\s+reused", result.stdout), result.stdout
    assert json.loads((run_dir / "metrics.json").read_text())["train/mee_wplus"] > 0


@pytest.mark.slow
def test_bad_command_lines_exit_with_clear_messages(trained, tmp_path):
    run_dir, data_dir, _ = trained
    unknown = run_script("train.py", "data=not_a_dataset", f"hydra.run.dir={tmp_path / 'a'}")
    assert unknown.returncode != 0 and "not_a_dataset" in unknown.stderr
    missing = run_script(
        "train.py",
        "data=ngsim_us101",
        f"data.root={tmp_path / 'nowhere'}",
        f"hydra.run.dir={tmp_path / 'b'}",
    )
    assert missing.returncode == 2 and "no such folder" in missing.stderr
    assert "Traceback" not in missing.stderr
    checkpoint = run_dir / "predictor" / "checkpoints" / "best.ckpt"
    other_grid = run_script(
        "train.py",
        "experiment=tiny",
        f"paths.data_dir={data_dir}",
        f"predictor.checkpoint={checkpoint}",
        "predictor.sampling.grid_cells=9",
        f"hydra.run.dir={tmp_path / 'c'}",
    )
    assert other_grid.returncode == 2 and "grid_cells" in other_grid.stderr
    not_a_run = run_script("evaluate.py", f"run_dir={tmp_path}")
    assert not_a_run.returncode == 2 and "not a training run folder" in not_a_run.stderr


def run_two_job_sweep(trained, sweep_dir: Path, launcher: list[str], swept: str) -> None:
    """A 2-job multirun of the tiny world reusing the trained predictor; both jobs finish."""
    run_dir, data_dir, _ = trained
    checkpoint = run_dir / "predictor" / "checkpoints" / "best.ckpt"
    result = run_script(
        "train.py",
        "-m",
        *launcher,
        f"hydra.sweep.dir={sweep_dir}",
        "experiment=tiny",
        f"paths.data_dir={data_dir}",
        f"predictor.checkpoint={checkpoint}",
        *PAPER_MODELS_ONLY,
        swept,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    for job in ("0", "1"):
        assert json.loads((sweep_dir / job / "metrics.json").read_text())["train/mee_wplus"] > 0


@pytest.mark.slow
def test_joblib_multirun_and_aggregation(trained, tmp_path):
    sweep_dir = tmp_path / "sweep"
    launcher = ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]
    run_two_job_sweep(trained, sweep_dir, launcher, "features.t_p=0.8,1.2")
    aggregated = subprocess.run(
        [sys.executable, "-m", "unpred.experiments.aggregate", f"multirun_dir={sweep_dir}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert aggregated.returncode == 0, aggregated.stderr
    best = json.loads((sweep_dir / "best.json").read_text())
    assert best["metric"] == "train/mee_wplus" and any(
        "features.t_p" in o for o in best["overrides"]
    )


@pytest.mark.slow
def test_optuna_search_runs_a_trial_and_minimises_the_objective(trained, tmp_path):
    run_dir, data_dir, _ = trained
    sweep_dir = tmp_path / "optuna"
    result = run_script(
        "train.py",
        "hparams_search=optuna",
        "hydra.sweeper.n_trials=1",
        f"hydra.sweep.dir={sweep_dir}",
        "experiment=tiny",
        f"paths.data_dir={data_dir}",
        f"predictor.checkpoint={run_dir / 'predictor' / 'checkpoints' / 'best.ckpt'}",
        *PAPER_MODELS_ONLY,
        # The sweeper's plumbing is under test, not the search space: the same keys in narrow
        # intervals around the defaults. In the full space the seeded first trial lands where
        # the baseline's cold fit creeps along a demonstration's positive-definite boundary
        # (hundreds of Newton iterations, 7 of this test's 8 minutes; docs/method/irl.md).
        "features.t_p=tag(log, interval(0.8, 1.25))",
        "features.t_f=tag(log, interval(0.8, 1.25))",
        "features.c=tag(log, interval(0.8, 1.25))",
        "features.c_p=tag(log, interval(1.6e4, 2.5e4))",
        "features.c_f=tag(log, interval(1.6e4, 2.5e4))",
        "preprocess.smoothing_s=interval(0.4, 0.6)",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    best = yaml.safe_load((sweep_dir / "optimization_results.yaml").read_text())
    assert set(best["best_params"]) == SWEPT
    trial = json.loads((sweep_dir / "0" / "metrics.json").read_text())
    assert best["best_value"] == pytest.approx(trial["train/mee_wplus"])


@pytest.mark.slow
def test_submitit_local_launcher_runs_a_sweep(trained, tmp_path):
    """The Slurm launcher's local executor: the same jobs, submitted as separate processes."""
    launcher = ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=20"]
    run_two_job_sweep(trained, tmp_path / "submitit", launcher, "features.c_p=50,500")


def test_sigma_as_the_runs_own_measure_is_the_observed_z_computed_once(trained, tmp_path):
    run_dir, data_dir, _ = trained
    cfg = train_config(run_dir, data_dir, "predictor.z.measure=sigma")
    prepared = data_stage(cfg)
    checkpoint = predictor_stage(cfg, prepared, run_dir)
    cache.STAGE_LOG.clear()
    sources = scenario_sources(cfg, prepared, checkpoint, tmp_path, ["observed", "sigma"])
    assert sources["sigma"] is sources["observed"]
    assert [(stage, action) for stage, action, _, _ in cache.STAGE_LOG] == [("z", "computed")]
    assert not (tmp_path / "z" / "sigma").exists()
