"""The preparation stage end to end on a short synthetic world, through the real config tree."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from unpred.data.prepare import prepare
from unpred.data.scenarios import ScenarioBatch
from unpred.schema import check
from unpred.utils.cli import CONF_DIR, to_plain
from unpred.utils.errors import DataError, StaleArtefactError

REPO = Path(__file__).resolve().parent.parent
US101_SLICE = REPO / "tests" / "fixtures" / "ngsim" / "us101_0750_slice.csv"


def prepare_config(tmp: Path, *overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "prepare",
            overrides=[f"paths.data_dir={tmp}", "data.generator.duration_s=40", *overrides],
        )
    check(cfg)  # as prepare.py does: the values of the composed config must work
    return to_plain(cfg.data), to_plain(cfg.preprocess), Path(cfg.cache_dir)


@pytest.fixture(scope="module")
def prepared_world(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("world")
    data, pre, out = prepare_config(tmp)
    return tmp, data, pre, out, prepare(data, pre, out)


def test_prepare_writes_scenarios_tracks_and_report(prepared_world):
    _, _, _, out, prepared = prepared_world
    assert not prepared.reused
    report = prepared.report()
    assert report["read"]["rows"] > 0 and report["lane_changes"]["kept"] > 0
    total = sum(report["scenarios"][s] for s in ("train", "val", "test"))
    assert total == report["scenarios"]["kept"] > 0
    train = prepared.load_scenarios("train")
    assert isinstance(train, ScenarioBatch) and len(train) == report["scenarios"]["train"]
    assert train.ego_actions.shape[1:] == (70, 2) and train.split == "train"
    # Scenarios start at the origin (docs/method/data.md#lane-change-scenarios) and keep the human's
    # heading.
    assert torch.allclose(
        train.ego_states[:, 0, :2], torch.zeros(len(train), 2, dtype=torch.float64)
    )
    tracks = prepared.load_tracks()
    assert {"heading", "speed", "turn_rate", "x_raw"} <= set(tracks.columns)
    assert len(tracks) == report["read"]["rows"]


def test_rerun_reuses_and_a_changed_setting_recomputes(prepared_world):
    tmp, data, pre, out, first = prepared_world
    assert prepare(data, pre, out).reused
    data2, pre2, out2 = prepare_config(tmp, "preprocess.smoothing_s=0.3")
    again = prepare(data2, pre2, out2)
    assert not again.reused and again.fingerprint != first.fingerprint
    assert again.out_dir != first.out_dir and first.scenario_path("train").is_file()
    with pytest.raises(StaleArtefactError):
        ScenarioBatch.load(again.scenario_path("train"), first.fingerprint)


def test_bad_input_names_file_row_column_and_keeps_previous_artefacts(prepared_world, tmp_path):
    _, data, pre, out, _ = prepared_world
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    broken_root = tmp_path / "broken"
    broken_root.mkdir()
    for name in ("trajectories-t0.txt", "trajectories-t1.txt", "trajectories-t2.txt"):
        lines = (Path(data["root"]) / name).read_text().splitlines()
        if name.endswith("t1.txt"):
            fields = lines[4].split()
            fields[4] = "abc"  # Local_X
            lines[4] = " ".join(fields)
        (broken_root / name).write_text("\n".join(lines) + "\n")
    bad = {**data, "root": str(broken_root), "generate": False}
    with pytest.raises(DataError) as info:
        prepare(bad, pre, out)
    assert info.value.row == 5 and info.value.column == "Local_X"
    assert "trajectories-t1.txt" in str(info.value)
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_preparation_shows_its_progress(prepared_world, tmp_path, capsys):
    _, data, pre, _, _ = prepared_world
    prepare(data, pre, tmp_path / "cache", force=True)
    err = capsys.readouterr().err
    assert "preparing synthetic:" in err and "step/s" in err
    assert "reading synthetic:" in err and "period/s" in err


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(REPO / "prepare.py"), *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.slow
def test_cli_missing_data_folder_exits_with_a_clear_message(tmp_path):
    result = run_cli(
        "data=ngsim_us101", f"data.root={tmp_path / 'nowhere'}", f"paths.data_dir={tmp_path}"
    )
    assert result.returncode == 2
    assert "data.root=" in result.stderr and "no such folder" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.slow
def test_cli_unknown_dataset_is_refused(tmp_path):
    result = run_cli("data=nonexistent_dataset", f"paths.data_dir={tmp_path}")
    assert result.returncode != 0
    assert "nonexistent_dataset" in result.stderr


@pytest.mark.slow
def test_cli_periods_sharing_rows_exit_with_one_line(tmp_path):
    # The real 07:50 slice (07:50:21-08:02:57) as the one file of all three periods, their
    # windows moved so that each holds rows and t0's reaches into t1's.
    shutil.copy(US101_SLICE, tmp_path / "morning.csv")
    result = run_cli(
        "data=ngsim_us101",
        f"data.root={tmp_path}",
        f"paths.data_dir={tmp_path}",
        *(f"data.periods.{p}.file=morning.csv" for p in ("t0", "t1", "t2")),
        "data.periods.t0.start='07:55'",
        "data.periods.t1.start='07:58'",
        "data.periods.t2.start='08:00'",
    )
    assert result.returncode == 2
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in result.stderr
    assert "morning.csv" in errors[0] and "periods 't0' and 't1' both hold" in errors[0]
