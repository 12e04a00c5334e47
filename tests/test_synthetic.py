"""The synthetic world: file format, determinism, traffic states, lane changes, planted effect.

Most checks read the generated NGSIM text back with pandas (not with the generator's own
arrays), so they test what downstream readers see. Short periods keep the file fast; the
full-length lane-change count is marked slow.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from unpred.data.report import DataReport
from unpred.data.synthetic import SyntheticConfig, generate_world, world_is_current
from unpred.data.synthetic.__main__ import SyntheticWorldConfig
from unpred.data.synthetic.__main__ import main as cli_main
from unpred.data.synthetic.ngsim_writer import NGSIM_COLUMNS, fixed_width_table
from unpred.data.tracks import FEET
from unpred.utils.errors import ConfigError
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

LANE_FT = 3.7 / FEET
SHORT = {"duration_s": 40.0, "preroll_s": 30.0}
"""A short world: enough for every check but the full-length lane-change count."""


def short_config(**overrides) -> SyntheticConfig:
    return build(SyntheticConfig, {**SHORT, **overrides}, "data.generator")


def read_txt(path: Path) -> pd.DataFrame:
    """An NGSIM text file as the 18 named columns, checking that every row has 18 numbers."""
    lines = path.read_text().splitlines()
    assert all(len(line.split()) == 18 for line in lines), "a row without 18 columns"
    return pd.read_csv(path, sep=r"\s+", header=None, names=list(NGSIM_COLUMNS))


@pytest.fixture(scope="module")
def clean_world(tmp_path_factory) -> dict[str, Path]:
    """Three short periods without measurement noise: exact geometry can be checked."""
    out = tmp_path_factory.mktemp("clean")
    return generate_world(out, short_config(noise_long_m=0.0, noise_lat_m=0.0))


@pytest.fixture(scope="module")
def clean_tracks(clean_world) -> dict[str, pd.DataFrame]:
    return {p: read_txt(clean_world[f"trajectories-{p}"]) for p in ("t0", "t1", "t2")}


def usable_lane_changes(df: pd.DataFrame, hold: int = 10, before: int = 20, after: int = 50) -> int:
    """Lane_ID flips between adjacent lanes, old lane held >= hold frames before and new >=
    hold after, with frames flip-before .. flip+after all in the vehicle's track."""
    count = 0
    for _, track in df.groupby("Vehicle_ID", sort=False):
        lane = track["Lane_ID"].to_numpy()
        frame = track["Frame_ID"].to_numpy()
        assert (np.diff(frame) == 1).all()
        for c in np.flatnonzero(lane[1:] != lane[:-1]) + 1:
            if abs(lane[c] - lane[c - 1]) != 1 or c < before or c + after >= len(lane):
                continue
            if (lane[c - hold : c] == lane[c - 1]).all() and (lane[c : c + hold] == lane[c]).all():
                count += 1
    return count


# --- config -----------------------------------------------------------------------------


def test_config_round_trip_and_unknown_keys():
    config = short_config(seed=7, planted_effect=False)
    stored = json.loads(json.dumps(config.to_dict()))
    assert build(SyntheticConfig, stored, "data.generator") == config
    assert config.seed == 7 and config.duration_s == 40.0
    with pytest.raises(ConfigError, match="data.generator.durration_s"):
        build(SyntheticConfig, {"durration_s": 10}, "data.generator")
    with pytest.raises(ConfigError, match="data.generator.planted_effect"):
        build(SyntheticConfig, {"planted_effect": "sometimes"}, "data.generator")
    with pytest.raises(ConfigError, match="duration_s"):
        build(SyntheticConfig, {"duration_s": -1}, "data.generator")
    with pytest.raises(ConfigError, match="duration_s must be finite"):
        build(SyntheticConfig, {"duration_s": float("inf")}, "data.generator")
    with pytest.raises(ConfigError, match="weave_amplitude_max_m"):
        build(SyntheticConfig, {"weave_amplitude_max_m": 2.0}, "data.generator")
    with pytest.raises(ConfigError, match="data.generator.periods.t0.inflow"):
        build(SyntheticConfig, {"periods": {"t0": {"inflow": 10}}}, "data.generator")
    with pytest.raises(ConfigError, match="unknown period"):
        generate_world("/nonexistent-never-written", config, periods=("t9",))


def test_config_from_the_hydra_section():
    from omegaconf import OmegaConf

    yaml = Path(__file__).parents[1] / "conf" / "data" / "synthetic.yaml"
    section = OmegaConf.load(yaml)
    section = OmegaConf.merge({"seed": 3}, {"data": section})
    generator = OmegaConf.to_container(section.data.generator, resolve=True)
    config = build(SyntheticConfig, generator, "data.generator")
    assert config.seed == 3 and config.planted_effect is True


# --- the number formatter -----------------------------------------------------------------


def test_fixed_width_table_known_rows():
    text = fixed_width_table(
        [np.array([1, 12345]), np.array([-12.25, 0.0004]), np.array([-0.0004, 9.999])], (0, 2, 3)
    ).decode()
    assert text.splitlines() == ["     1 -12.25 0.000", " 12345   0.00 9.999"]


def test_fixed_width_table_matches_python_formatting():
    rng = np.random.default_rng(0)
    values = rng.normal(0.0, 1e4, 2000) * rng.choice([1e-4, 1.0], 2000)
    ints = rng.integers(-(10**12), 10**13, 2000)
    table = fixed_width_table([ints, values, values], (0, 3, 1), chunk_rows=300)
    text = table.decode().splitlines()
    assert table == fixed_width_table([ints, values, values], (0, 3, 1))
    for line, i, v in zip(text, ints, values, strict=True):
        a, b, c = line.split()
        assert a == str(i)
        assert abs(float(b) - v) <= 0.0005 + 1e-9 and len(b.split(".")[1]) == 3
        assert abs(float(c) - v) <= 0.05 + 1e-9 and len(c.split(".")[1]) == 1


# --- files, determinism, manifest ---------------------------------------------------------


def test_same_seed_gives_identical_bytes(tmp_path):
    config = short_config(duration_s=15.0, preroll_s=10.0)
    a = generate_world(tmp_path / "a", config, periods=("t1",))
    b = generate_world(tmp_path / "b", config, periods=("t1",))
    c = generate_world(tmp_path / "c", dataclasses.replace(config, seed=1), periods=("t1",))
    for key in a:
        assert a[key].read_bytes() == b[key].read_bytes(), key
    assert a["trajectories-t1"].read_bytes() != c["trajectories-t1"].read_bytes()


def test_manifest_vouches_for_the_files(tmp_path):
    config = short_config(duration_s=5.0, preroll_s=5.0)
    paths = generate_world(tmp_path, config, periods=("t0",))
    manifest = json.loads(paths["manifest"].read_text())
    assert sorted(manifest["files"]) == [
        "erratic-t0.csv",
        "lane_changes-t0.csv",
        "trajectories-t0.txt",
    ]
    assert build(SyntheticConfig, manifest["config"], "data.generator") == config
    assert world_is_current(tmp_path, config, ("t0",))
    assert not world_is_current(tmp_path, dataclasses.replace(config, seed=5), ("t0",))
    assert not world_is_current(tmp_path, config, ("t0", "t1"))
    with open(paths["trajectories-t0"], "ab") as handle:
        handle.write(b"1 2 3\n")
    assert not world_is_current(tmp_path, config, ("t0",))
    # A regeneration removes the manifest first: until it is back the world is incomplete.
    paths["manifest"].unlink()
    assert not world_is_current(tmp_path, config, ("t0",))
    assert not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())


def test_ngsim_columns_units_and_order(clean_tracks):
    for p, df in clean_tracks.items():
        ints = ["Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "v_Class", "Lane_ID"]
        assert all(pd.api.types.is_integer_dtype(df[c]) for c in ints + ["Preceding", "Following"])
        key = df["Vehicle_ID"].to_numpy() * 10**6 + df["Frame_ID"].to_numpy()
        assert (np.diff(key) > 0).all(), "rows sorted by vehicle then frame"
        counts = df.groupby("Vehicle_ID")["Frame_ID"].transform("size")
        assert (df["Total_Frames"] == counts).all()
        period_ms = {"t0": 0, "t1": 1, "t2": 2}[p] * 900000
        expected_ms = 1118847000000 + period_ms + (df["Frame_ID"] - 1) * 100
        assert (df["Global_Time"] == expected_ms).all()
        assert set(df["v_Class"]) <= {2, 3} and set(df["Lane_ID"]) <= {1, 2, 3, 4, 5}
        # Feet: lanes 12.14 ft apart, cars about 15 ft long, the section about 1969 ft.
        lane_x = df.groupby("Lane_ID")["Local_X"].median()
        assert np.allclose(np.diff(lane_x.to_numpy()), LANE_FT, atol=0.5)
        assert 13.0 < df.loc[df["v_Class"] == 2, "v_Length"].median() < 17.5
        assert df["Local_Y"].min() >= 0.0 and df["Local_Y"].max() <= 600.0 / FEET + 1e-3
        # Speed in ft/s agrees with the steps of Local_Y (trapezoidal steps: v_new - a dt / 2).
        same = df["Vehicle_ID"].diff() == 0
        step = df["Local_Y"].diff()[same] / 0.1
        implied = df["v_Vel"][same] - 0.5 * df["v_Acc"][same] * 0.1
        assert np.abs(step - implied).max() < 0.05
        # Global coordinates are the local ones rotated and shifted: distances agree.
        gd = np.hypot(df["Global_X"].diff()[same], df["Global_Y"].diff()[same])
        ld = np.hypot(df["Local_X"].diff()[same], df["Local_Y"].diff()[same])
        assert np.abs(gd - ld).max() < 0.01


def test_local_y_is_the_front(clean_tracks):
    df = clean_tracks["t1"]
    first = df.groupby("Vehicle_ID").head(1)
    entering = first[first["Frame_ID"] > 1]
    # A vehicle appears when its front passes y = 0: within one step of it, not half a length.
    assert len(entering) > 50
    assert (entering["Local_Y"] <= entering["v_Vel"] * 0.1 + 0.01).all()
    centre = df["Local_Y"] - df["v_Length"] / 2
    assert centre.min() < 0.0 < df["Local_Y"].min() + 1e-9


def test_neighbour_columns_and_no_collisions(clean_tracks):
    for df in clean_tracks.values():
        frame = df.set_index(["Vehicle_ID", "Frame_ID"])
        has = df["Preceding"] > 0
        lead = frame.loc[list(zip(df.loc[has, "Preceding"], df.loc[has, "Frame_ID"], strict=True))]
        ego = df[has]
        assert (lead["Lane_ID"].to_numpy() == ego["Lane_ID"].to_numpy()).all()
        headway = lead["Local_Y"].to_numpy() - ego["Local_Y"].to_numpy()
        assert np.allclose(headway, ego["Space_Headway"].to_numpy(), atol=0.02)
        gap_m = (headway - lead["v_Length"].to_numpy()) * FEET
        assert gap_m.min() > 0.4, "bumper gaps in a lane stay positive"
        # The same from scratch: sort each frame's lane by position.
        s = df.sort_values(["Frame_ID", "Lane_ID", "Local_Y"])
        same = (s["Frame_ID"].diff() == 0) & (s["Lane_ID"].diff() == 0)
        gaps = (s["Local_Y"] - s["v_Length"] - s["Local_Y"].shift())[same] * FEET
        assert gaps.min() > 0.4


# --- traffic states -----------------------------------------------------------------------


def test_mean_speeds_fall_from_free_flow_to_congestion(clean_tracks):
    speed = {p: df["v_Vel"].mean() * FEET for p, df in clean_tracks.items()}
    assert speed["t0"] > speed["t1"] > speed["t2"], speed
    assert 24.0 <= speed["t0"] <= 30.0, speed
    assert 5.0 <= speed["t2"] <= 12.0, speed


def test_erratic_drivers_are_labelled_and_visible(clean_world, clean_tracks):
    labels = pd.concat(
        [pd.read_csv(clean_world[f"erratic-{p}"]).assign(file_period=p) for p in ("t0", "t1", "t2")]
    )
    for p, df in clean_tracks.items():
        assert set(labels.loc[labels["file_period"] == p, "vehicle_id"]) == set(df["Vehicle_ID"])
    assert 0.06 <= labels["erratic"].mean() <= 0.14
    assert set(labels["kind"]) == {"none", "weave", "speed", "both"}
    assert ((labels["kind"] != "none") == (labels["erratic"] == 1)).all()
    weave = labels[labels["kind"].isin(["weave", "both"])]
    assert weave["amplitude"].between(0.3, 0.9).all() and weave["period"].between(2, 6).all()
    speedy = labels[labels["kind"].isin(["speed", "both"])]
    assert speedy["speed_amplitude"].between(1, 3).all()
    calm = labels[labels["kind"] == "none"]
    assert (calm[["amplitude", "period", "speed_amplitude", "speed_period"]] == 0).all().all()

    # Without noise, a weaver's offset from its lane centre swings up to its amplitude;
    # other drivers keep to the centre (but for lane changes whose flip is not recorded,
    # hence medians and quantiles over long tracks that stay in one lane).
    n_weavers = n_calm = 0
    for p, df in clean_tracks.items():
        lab = labels[labels["file_period"] == p].set_index("vehicle_id")
        offset = (df["Local_X"] * FEET - (df["Lane_ID"] - 0.5) * 3.7).abs()
        by_vehicle = df.groupby("Vehicle_ID")["Lane_ID"]
        steady = (by_vehicle.transform("nunique") == 1) & (by_vehicle.transform("size") > 200)
        per_vehicle = offset[steady].groupby(df.loc[steady, "Vehicle_ID"])
        swing, typical, most = per_vehicle.max(), per_vehicle.median(), per_vehicle.quantile(0.8)
        weaves = lab.loc[swing.index, "kind"].isin(["weave", "both"])
        amplitude = lab.loc[swing.index, "amplitude"][weaves]
        assert (typical[~weaves] < 1e-3).all()
        assert (swing[weaves] > 0.5 * amplitude).all() and (most[weaves] < amplitude + 1e-3).all()
        n_weavers += int(weaves.sum())
        n_calm += int((~weaves).sum())
    assert n_weavers >= 5 and n_calm >= 50


def test_measurement_noise_is_correlated_and_sized(tmp_path):
    config = short_config(duration_s=30.0, preroll_s=10.0)
    noisy = generate_world(tmp_path / "n", config, periods=("t0",))
    clean = generate_world(
        tmp_path / "c", dataclasses.replace(config, noise_long_m=0.0, noise_lat_m=0.0), ("t0",)
    )
    a, b = read_txt(noisy["trajectories-t0"]), read_txt(clean["trajectories-t0"])
    # Same seed: the same traffic, only the reported positions differ.
    for col in ("Vehicle_ID", "Frame_ID", "Lane_ID", "v_Vel"):
        assert (a[col] == b[col]).all()
    for col, sigma in (("Local_Y", 0.3), ("Local_X", 0.12)):
        e = (a[col] - b[col]).to_numpy() * FEET
        assert 0.8 * sigma < e.std() < 1.2 * sigma
        same = a["Vehicle_ID"].to_numpy()[1:] == a["Vehicle_ID"].to_numpy()[:-1]
        lag1 = np.corrcoef(e[1:][same], e[:-1][same])[0, 1]
        assert 0.6 < lag1 < 0.85, lag1  # AR(1) with exp(-0.1 / 0.3) = 0.72


# --- lane changes -------------------------------------------------------------------------


def test_lane_change_ground_truth_matches_the_tracks(clean_world, clean_tracks):
    for p, df in clean_tracks.items():
        truth = pd.read_csv(clean_world[f"lane_changes-{p}"])
        labels = pd.read_csv(clean_world[f"erratic-{p}"]).set_index("vehicle_id")
        assert len(truth) > 10
        assert truth["duration_s"].between(3.0, 7.0).all()
        assert ((truth["to_lane"] - truth["from_lane"]).abs() == 1).all()
        x = df.set_index(["Vehicle_ID", "Frame_ID"])["Local_X"] * FEET
        lane = df.set_index(["Vehicle_ID", "Frame_ID"])["Lane_ID"]
        checked = 0
        for row in truth.itertuples():
            assert lane[(row.vehicle_id, row.frame)] == row.to_lane
            assert lane[(row.vehicle_id, row.frame - 1)] == row.from_lane
            if labels.loc[row.vehicle_id, "kind"] in ("weave", "both"):
                continue
            # The quintic: from centre to centre in exactly duration_s, moving all the time.
            end = row.start_frame - 1 + round(row.duration_s * 10)
            frames = np.arange(row.start_frame - 1, end + 1)
            keys = [(row.vehicle_id, f) for f in frames]
            if not all(k in x.index for k in keys):
                continue
            path = x.loc[keys].to_numpy()
            c_from, c_to = (row.from_lane - 0.5) * 3.7, (row.to_lane - 0.5) * 3.7
            assert abs(path[0] - c_from) < 1e-3 and abs(path[-1] - c_to) < 1e-3
            # Monotone (the first and last steps are below the file's 0.001 ft rounding),
            # and still moving a second before the end: the move lasts the full duration.
            assert (np.diff(path) * np.sign(c_to - c_from) > -1e-6).all()
            assert abs(path[-11] - c_to) > 0.01 and abs(path[10] - c_from) > 0.01
            checked += 1
        assert checked >= 5


def test_lane_changes_per_minute(clean_tracks):
    # 40 s periods: the default length scales this to 150+ per period (see the slow test).
    for p, df in clean_tracks.items():
        assert usable_lane_changes(df) >= 25, p


@pytest.mark.slow
def test_default_world_has_150_usable_lane_changes_per_period(tmp_path):
    paths = generate_world(tmp_path, SyntheticConfig())
    for p in ("t0", "t1", "t2"):
        n = usable_lane_changes(read_txt(paths[f"trajectories-{p}"]))
        assert n >= 150, (p, n)


def _min_gaps_to_erratic(
    paths: dict[str, Path], period: str, leaders_only: bool = False, reduce=np.nanmin
) -> np.ndarray:
    """Per lane change with an erratic target-lane neighbour (only leaders if ``leaders_only``):
    ``reduce`` (the smallest by default) of the bumper gap (m) to it from 2 s before to 5 s
    after the flip."""
    df = read_txt(paths[f"trajectories-{period}"])
    truth = pd.read_csv(paths[f"lane_changes-{period}"])
    erratic = pd.read_csv(paths[f"erratic-{period}"]).set_index("vehicle_id")["erratic"]
    pos = df.set_index(["Vehicle_ID", "Frame_ID"])[["Local_Y", "v_Length"]]
    gaps = []
    for row in truth[truth["involved_erratic"] == 1].itertuples():
        keys = [(row.vehicle_id, f) for f in range(row.frame - 20, row.frame + 51)]
        ego = pos.reindex(keys)
        for other, ahead in ((row.target_preceding, True), (row.target_following, False)):
            if other == 0 or not erratic[other] or (leaders_only and not ahead):
                continue
            nb = pos.reindex([(other, f) for f in range(row.frame - 20, row.frame + 51)])
            if ahead:
                gap = (
                    nb["Local_Y"].to_numpy() - nb["v_Length"].to_numpy() - ego["Local_Y"].to_numpy()
                )
            else:
                gap = (
                    ego["Local_Y"].to_numpy()
                    - ego["v_Length"].to_numpy()
                    - nb["Local_Y"].to_numpy()
                )
            if np.isfinite(gap).any():
                gaps.append(reduce(gap) * FEET)
    return np.asarray(gaps)


def test_planted_effect_keeps_lane_changers_away_from_erratic_neighbours(tmp_path):
    # More erratic drivers than the default, so a short run has enough such lane changes.
    config = short_config(erratic_fraction=0.3, duration_s=60.0)
    on = generate_world(tmp_path / "on", config, periods=("t1",))
    off = generate_world(
        tmp_path / "off", dataclasses.replace(config, planted_effect=False), ("t1",)
    )
    gaps_on, gaps_off = _min_gaps_to_erratic(on, "t1"), _min_gaps_to_erratic(off, "t1")
    assert len(gaps_on) >= 10 and len(gaps_off) >= 10
    assert np.median(gaps_on) > 1.4 * np.median(gaps_off), (np.median(gaps_on), np.median(gaps_off))
    # The control: without the effect the generator does not tell erratic neighbours apart.
    assert (pd.read_csv(off["lane_changes-t1"])["involved_erratic"] == 1).mean() > 0.2


def test_the_shrunk_gap_form_of_the_effect_keeps_lane_changers_further_back(tmp_path):
    # Only the IDM's view of an erratic target-lane leader differs between the two worlds.
    config = short_config(
        erratic_fraction=0.3,
        duration_s=60.0,
        erratic_time_gap_factor=1.0,
        erratic_min_gap_extra_m=0.0,
    )
    plain = generate_world(tmp_path / "plain", config, periods=("t1",))
    shrunk = generate_world(
        tmp_path / "shrunk", dataclasses.replace(config, erratic_gap_shrink_m2=800.0), ("t1",)
    )

    # The acceptance test is the same in both, so compare the gap the ego keeps afterwards.
    def last(gap):
        return gap[np.isfinite(gap)][-1]

    gaps_plain, gaps_shrunk = (
        _min_gaps_to_erratic(w, "t1", leaders_only=True, reduce=last) for w in (plain, shrunk)
    )
    assert len(gaps_plain) >= 10 and len(gaps_shrunk) >= 10
    assert np.median(gaps_shrunk) > 1.1 * np.median(gaps_plain), (
        np.median(gaps_shrunk),
        np.median(gaps_plain),
    )
    with pytest.raises(ConfigError, match="erratic_gap_shrink_m2"):
        short_config(erratic_gap_shrink_m2=-1.0).validate()


# --- CLI and reader -------------------------------------------------------------------------


def cli(*overrides: str) -> int:
    """Exit status of ``python -m unpred.data.synthetic OVERRIDES``, run in-process (Hydra
    leaves the test process's logging alone)."""
    return run_app(cli_main, [*overrides, "hydra/job_logging=none", "hydra/hydra_logging=none"])


def test_cli_writes_a_world(tmp_path):
    rc = cli(f"out={tmp_path}", "seed=4", "duration_s=5", "periods=[t2]")
    assert rc == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["config"]["seed"] == 4 and manifest["config"]["duration_s"] == 5.0
    assert manifest["config"]["planted_effect"] is True
    assert manifest["periods"] == ["t2"]
    assert (tmp_path / ".hydra" / "overrides.yaml").is_file()  # Hydra's files beside the world
    assert cli(f"out={tmp_path / 'x'}", "duration_s=-3") == 2
    args = [f"out={tmp_path / 'y'}", "duration_s=2", "periods=[t0]"]
    assert cli(*args, "planted_effect=false") == 0
    assert (
        json.loads((tmp_path / "y" / "manifest.json").read_text())["config"]["planted_effect"]
        is False
    )


def test_cli_bad_keys_are_bad_input_naming_the_key(tmp_path, capsys):
    out = f"out={tmp_path / 'world'}"
    for overrides, named in (
        ((out, "durration_s=5"), "'durration_s'"),  # fails at composition
        ((out, "seed=one"), "seed=one"),
        (("seed=1",), "out"),  # left ???
    ):
        assert cli(*overrides) == 2, overrides
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0], (overrides, err)
    assert not any(tmp_path.iterdir()), "nothing written"
    assert cli(out, "+preroll_s=5") == 2  # not a key of the command, even when appended
    assert "preroll_s" in capsys.readouterr().err
    assert not (tmp_path / "world" / "manifest.json").exists()
    assert cli("--cfg", "job") == 0
    shown = capsys.readouterr().out
    assert all(f"{key}:" in shown for key in SyntheticWorldConfig.__dataclass_fields__)


@pytest.mark.slow
def test_python_m_exits_2_on_a_typo_naming_the_key(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "unpred.data.synthetic", f"out={tmp_path}", "planted=false"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={
            **os.environ,
            "PYTHONPATH": os.pathsep.join(
                [str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]
            ),
        },
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [
        "error: Could not override 'planted': Key 'planted' not in 'SyntheticWorldConfig'"
    ]
    assert not any(tmp_path.iterdir()), "nothing written"


def test_the_ngsim_reader_reads_the_world(clean_world, clean_tracks):
    ngsim = pytest.importorskip("unpred.data.readers.ngsim")
    report = DataReport()
    tracks = ngsim.read_ngsim(
        clean_world["trajectories-t1"],
        dataset="synthetic",
        period="t1",
        report=report,
        timezone="UTC",
    )
    raw = clean_tracks["t1"]
    assert len(tracks) == len(raw)
    assert tracks["vehicle_id"].nunique() == raw["Vehicle_ID"].nunique()
    # The reader's centre is the front minus half the length, in metres.
    merged = tracks.merge(
        raw, left_on=["vehicle_id", "frame"], right_on=["Vehicle_ID", "Frame_ID"], how="inner"
    )
    assert len(merged) == len(raw)
    assert np.allclose(merged["y"], (merged["Local_Y"] - merged["v_Length"] / 2) * FEET, atol=1e-6)
    assert np.allclose(merged["x"], merged["Local_X"] * FEET, atol=1e-6)
    assert (merged["lane"] == merged["Lane_ID"]).all()
