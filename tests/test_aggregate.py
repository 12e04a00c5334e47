"""Sweep aggregation on hand-made Hydra multirun folders in the layout Hydra writes."""

import json
import math

import pandas as pd
import pytest
from app_helpers import (
    assert_bad_input_names_the_key,
    assert_cfg_job_shows_every_key,
    assert_python_m_refuses_a_typo,
    run_in_process,
)
from hydra import compose, initialize_config_dir

from unpred.experiments.aggregate import (
    CONFIG_NAME,
    AggregateConfig,
    best_job,
    collect_jobs,
    flatten_metrics,
    main,
    parse_override,
    write_summary,
)
from unpred.utils.cli import CONF_DIR
from unpred.utils.errors import ConfigError

T_P = "reward.feature_config.t_p"
C = "reward.feature_config.c"


def command(tmp_path, *overrides: str) -> int:
    """Exit status of ``python -m unpred.experiments.aggregate OVERRIDES``, run in-process
    (Hydra's own files in tmp_path/hydra)."""
    return run_in_process(main, tmp_path, *overrides)


def make_job(root, num, overrides, metrics=None, raw_metrics=None):
    """One job folder: .hydra/overrides.yaml as Hydra writes it, and metrics.json if given."""
    job = root / str(num)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(
        "".join(f"- {o}\n" for o in overrides) or "[]\n", encoding="utf-8"
    )
    if metrics is not None:
        (job / "metrics.json").write_text(json.dumps(metrics), encoding="utf-8")
    if raw_metrics is not None:
        (job / "metrics.json").write_text(raw_metrics, encoding="utf-8")
    return job


@pytest.fixture
def sweep(tmp_path):
    """3 jobs over t_p and c: job 0 flat metrics, job 1 unfinished, job 2 nested metrics."""
    root = tmp_path / "multirun" / "train" / "2026-01-01_00-00-00"
    make_job(
        root,
        0,
        [f"{T_P}=1.0", f"{C}=0.5"],
        {"train/mee_w": 4.0, "train/mee_wplus": 3.5, "test/mee_wplus": 3.0},
    )
    make_job(root, 1, [f"{T_P}=2.0", f"{C}=0.5"])
    make_job(
        root,
        2,
        [f"{T_P}=2.0", f"{C}=1"],
        {"train": {"mee_w": 4.0, "mee_wplus": 3.25}, "test": {"mee_wplus": 3.75}},
    )
    (root / "multirun.yaml").write_text("hydra: {}\n", encoding="utf-8")
    (root / ".submitit").mkdir()  # launcher bookkeeping, not a job
    return root


def test_collect_jobs_one_row_per_job(sweep):
    df = collect_jobs(sweep)
    assert df["job"].tolist() == [0, 1, 2]
    assert df["status"].tolist() == ["ok", "missing", "ok"]
    assert df[T_P].tolist() == [1.0, 2.0, 2.0]
    assert df[C].tolist() == [0.5, 0.5, 1.0]
    assert df.attrs["metric_columns"] == ["train/mee_w", "train/mee_wplus", "test/mee_wplus"]
    assert df["train/mee_wplus"].iloc[[0, 2]].tolist() == [3.5, 3.25]
    assert df.loc[1, ["train/mee_w", "train/mee_wplus", "test/mee_wplus"]].isna().all()
    assert "metrics.json" in df.loc[1, "note"]
    assert df.loc[2, "overrides"] == [f"{T_P}=2.0", f"{C}=1"]


def test_best_job_is_the_lowest_training_mee(sweep):
    df = collect_jobs(sweep)
    assert best_job(df) == {
        "job": 2,
        "overrides": [f"{T_P}=2.0", f"{C}=1"],
        "metric": "train/mee_wplus",
        "value": 3.25,
    }
    assert best_job(df, "test/mee_wplus")["job"] == 0


def test_write_summary_files(sweep, tmp_path):
    paths = write_summary(collect_jobs(sweep), tmp_path / "out", "train/mee_wplus")
    assert set(paths) == {"csv", "md", "best"}
    table = pd.read_csv(paths["csv"])
    assert table["job"].tolist() == [2, 0, 1]  # sorted by the metric, the unfinished job last
    assert table["status"].tolist() == ["ok", "ok", "missing"]
    assert table.columns[:4].tolist() == ["job", "status", T_P, C]
    assert math.isnan(table.loc[2, "train/mee_wplus"])
    md = paths["md"].read_text(encoding="utf-8").splitlines()
    assert "best: job 2 with train/mee_wplus = 3.25" in md[2]
    assert md[4].startswith(f"| job | status | {T_P} | {C} | train/mee_w |")
    assert md[6].startswith("| 2 | ok | 2 | 1 | 4 | 3.25 | 3.75 |")
    assert md[8].startswith("| 1 | missing | 2 | 0.5 | n/a | n/a | n/a |")
    assert json.loads(paths["best"].read_text())["job"] == 2


def test_main_writes_into_the_sweep_folder_and_names_the_best(sweep, tmp_path, capsys):
    assert command(tmp_path, f"multirun_dir={sweep}", "metric=test/mee_wplus") == 0
    out = capsys.readouterr().out
    assert f"best: job 0 with test/mee_wplus = 3 (lowest): {T_P}=1.0 {C}=0.5" in out
    assert "missing" in out
    best = json.loads((sweep / "best.json").read_text())
    assert best == {
        "job": 0,
        "overrides": [f"{T_P}=1.0", f"{C}=0.5"],
        "metric": "test/mee_wplus",
        "value": 3.0,
    }
    assert (sweep / "sweep_summary.csv").is_file() and (sweep / "sweep_summary.md").is_file()
    assert command(tmp_path, f"multirun_dir={sweep}", f"out={tmp_path / 'elsewhere'}") == 0
    assert json.loads((tmp_path / "elsewhere" / "best.json").read_text())["job"] == 2


def test_failed_jobs_are_listed_and_jobs_sort_numerically(tmp_path):
    make_job(tmp_path, 10, ["+reward=unpredictability"], {"train/mee_wplus": 2.0})
    make_job(tmp_path, 2, ["+reward=baseline"], raw_metrics='{"train/mee_wplus": 1.0,')
    make_job(tmp_path, 3, ["+reward=baseline"], {"train/mee_wplus": "n/a"})
    make_job(tmp_path, 4, [], {"train/mee_wplus": None})
    df = collect_jobs(tmp_path)
    assert df["job"].tolist() == [2, 3, 4, 10]
    assert df["status"].tolist() == ["failed", "failed", "ok", "ok"]
    assert "train/mee_wplus" in df.loc[1, "note"]
    assert df["reward"].tolist()[:2] == ["baseline", "baseline"]
    assert best_job(df)["job"] == 10  # job 4 has no value (null), failed jobs none


def test_jobs_that_stopped_half_way_are_incomplete(tmp_path):
    make_job(tmp_path, 0, ["seed=1"], {"train/mee_wplus": 2.0})
    make_job(tmp_path, 1, ["seed=2"], {"irl/baseline/log_likelihood": -10.0})
    make_job(tmp_path, 2, ["seed=3"])
    paths = write_summary(collect_jobs(tmp_path), tmp_path)
    table = pd.read_csv(paths["csv"], keep_default_na=False)
    assert table["status"].tolist() == ["ok", "incomplete", "missing"]
    assert table["note"].tolist() == ["", "no train/mee_wplus", "no metrics.json"]


def test_parse_override_and_flatten():
    assert parse_override("++a.b=2.5") == ("a.b", 2.5)
    assert parse_override("seed=7") == ("seed", 7)
    assert parse_override("data=ngsim_us101") == ("data", "ngsim_us101")
    assert parse_override("~trainer.logger") == ("trainer.logger", None)
    assert flatten_metrics({"irl": {"baseline": {"ll": -3}}, "x": 1.5}) == {
        "irl/baseline/ll": -3.0,
        "x": 1.5,
    }
    with pytest.raises(ValueError, match="'x'"):
        flatten_metrics({"x": True})


def test_override_key_named_like_a_fixed_column_is_prefixed(tmp_path):
    make_job(tmp_path, 0, ["status=1"], {"train/mee_wplus": 1.0})
    df = collect_jobs(tmp_path)
    assert df["status"].tolist() == ["ok"]
    assert df["override:status"].tolist() == [1]


def test_bad_folders_exit_with_code_2(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert command(tmp_path, f"multirun_dir={empty}") == 2
    assert f"{empty}: no job subfolders" in capsys.readouterr().err

    assert command(tmp_path, f"multirun_dir={tmp_path / 'nowhere'}") == 2
    assert "not a folder" in capsys.readouterr().err

    make_job(tmp_path / "unfinished", 0, ["seed=1"])
    make_job(tmp_path / "unfinished", 1, ["seed=2"], {"test/mee_w": 1.0})
    assert command(tmp_path, f"multirun_dir={tmp_path / 'unfinished'}") == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'unfinished'}: no job has the metric 'train/mee_wplus'" in err
    assert "test/mee_w" in err  # the metrics it does have
    assert not (tmp_path / "unfinished" / "best.json").exists()

    with pytest.raises(ConfigError, match="not valid YAML"):
        bad = make_job(tmp_path / "broken", 0, [])
        (bad / ".hydra" / "overrides.yaml").write_text("- [unclosed\n", encoding="utf-8")
        collect_jobs(tmp_path / "broken")


def test_bad_keys_are_bad_input_naming_the_key(sweep, tmp_path, capsys):
    assert_bad_input_names_the_key(
        command,
        tmp_path,
        capsys,
        (
            ((f"multirun_dir={sweep}", "metrc=test/mee_wplus"), "'metrc'"),  # fails at composition
            ((f"multirun_dir={sweep}", "+metrc=test/mee_wplus"), "metrc"),
            (("metric=test/mee_wplus",), "multirun_dir"),  # left ???
        ),
    )
    assert not (sweep / "best.json").exists()


def test_the_command_shows_every_key_and_keeps_hydra_files_out_of_the_sweep(tmp_path, capsys):
    assert_cfg_job_shows_every_key(command, tmp_path, capsys, AggregateConfig)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(CONFIG_NAME, overrides=["multirun_dir=m"], return_hydra_config=True)
    assert cfg.hydra.run.dir.startswith("outputs/aggregate/")
    assert cfg.metric == "train/mee_wplus" and cfg.out is None


@pytest.mark.slow
def test_python_m_exits_2_on_a_typo_naming_the_key(tmp_path):
    assert_python_m_refuses_a_typo(
        "unpred.experiments.aggregate",
        ["multirun=m"],
        tmp_path,
        "error: Could not override 'multirun': Key 'multirun' not in 'AggregateConfig'",
    )
