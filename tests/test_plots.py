"""The figures: which cars, colours, lanes and fades a snapshot draws, band values, files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from matplotlib import colors as mcolors
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from PIL import Image
from scenario_factory import LANE, M, lane_change_batch

from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.evaluation import plots
from unpred.reward.dynamics import rollout
from unpred.utils.errors import ConfigError, DataError

K = 70
ERRATIC = 2  # target_preceding carries the large z in scenario 0
GAP = range(30, 41)  # steps at which origin_following (slot 1) is missing in scenario 0


def _z(n: int, k: int) -> torch.Tensor:
    """(n, M, k+1): small z everywhere, one large slot per scenario (2, then 1)."""
    z = torch.full((n, M, k + 1), 0.1, dtype=torch.float64)
    z[0, ERRATIC] = 1.5 + 0.01 * torch.arange(k + 1)
    if n > 1:
        z[1, 1] = 2.0
    return z


def _scene(k: int = K) -> ScenarioBatch:
    mask = torch.ones(2, M, k + 1, dtype=torch.bool)
    if k >= GAP[-1]:
        mask[0, 1, GAP.start : GAP.stop] = False
    scene = lane_change_batch(n=2, k=k, seed=3, mask=mask)
    return scene.with_z(_z(2, k) * mask)


def _plans(scene: ScenarioBatch) -> dict[str, torch.Tensor]:
    """Two plausible plans: the human's actions with a sharper and a gentler turn."""
    x0 = scene.ego_states[:, 0]

    def plan(scale_v: float, scale_omega: float) -> torch.Tensor:
        scale = torch.tensor([scale_v, scale_omega], dtype=torch.float64)
        return torch.cat([x0[:, None], rollout(x0, scene.ego_actions * scale)], dim=1)

    return {"baseline": plan(1.02, 1.3), "unpredictability": plan(0.99, 1.1)}


@pytest.fixture(scope="module")
def scene() -> ScenarioBatch:
    return _scene()


@pytest.fixture(scope="module")
def plans(scene: ScenarioBatch) -> dict[str, torch.Tensor]:
    return _plans(scene)


def _by_gid(artists, prefix: str) -> list:
    return [a for a in artists if (a.get_gid() or "").startswith(prefix)]


def _rgb(colour) -> tuple[float, float, float]:
    return mcolors.to_rgb(colour)


# --------------------------------------------------------------------------- pure helpers


def test_most_unpredictable_slot_is_the_largest_mean_where_present(scene):
    assert plots.most_unpredictable_slot(scene, 0) == ERRATIC
    assert plots.most_unpredictable_slot(scene, 1) == 1


def test_most_unpredictable_slot_means_over_present_steps_only():
    mask = torch.ones(1, M, 11, dtype=torch.bool)
    mask[0, 0, 3:] = False  # slot 0 seen 3 steps at z = 1.0: the largest mean, smallest sum
    scene = lane_change_batch(n=1, k=10, mask=mask)
    z = torch.full((1, M, 11), 0.8, dtype=torch.float64)
    z[0, 0] = 1.0
    z[0, 3, ~mask[0, 3]] = 0.0
    assert plots.most_unpredictable_slot(scene.with_z(z), 0) == 0
    z[0, 1, 5] = 100.0  # a large z at a step where slot 1 is present wins ...
    assert plots.most_unpredictable_slot(scene.with_z(z), 0) == 1
    z[0, 1, 5] = 0.8
    z[0, 0, 7] = 100.0  # ... one where slot 0 is absent does not count
    assert plots.most_unpredictable_slot(scene.with_z(z), 0) == 0


def test_most_unpredictable_slot_is_none_without_z_or_neighbours():
    scene = lane_change_batch(n=1, k=10)
    assert plots.most_unpredictable_slot(scene.with_z(torch.zeros_like(scene.z)), 0) is None
    empty = lane_change_batch(n=1, k=10, mask=torch.zeros(1, M, 11, dtype=torch.bool))
    assert plots.most_unpredictable_slot(empty, 0) is None
    with pytest.raises(ConfigError, match="index 1"):
        plots.most_unpredictable_slot(empty, 1)


def test_car_corners_are_a_rotated_4_5_by_1_8_rectangle():
    psi = 0.3
    corners = plots.car_corners(2.0, 5.0, psi)
    edges = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
    np.testing.assert_allclose(sorted(edges), [1.8, 1.8, 4.5, 4.5])
    np.testing.assert_allclose(corners.mean(axis=0), [2.0, 5.0])
    front = corners[:2].mean(axis=0)  # the first two corners are the front ones
    np.testing.assert_allclose(front, [2.0 + 2.25 * math.cos(psi), 5.0 + 2.25 * math.sin(psi)])


def test_neighbour_headings_follow_motion_and_fall_back_when_still():
    k1 = 6
    t = np.arange(k1, dtype=float)
    heading = 1.2
    moving = np.stack([t * math.cos(heading), t * math.sin(heading)], axis=-1)
    still = np.zeros((k1, 2))
    pos = np.stack([moving, still])
    mask = np.ones((2, k1), dtype=bool)
    mask[0, 4:] = False  # track ends: the last present step uses the backward difference
    psi = plots.neighbour_headings(pos, mask, fallback=math.pi / 2)
    np.testing.assert_allclose(psi[0, :4], heading)
    np.testing.assert_allclose(psi[1], math.pi / 2)


def test_history_alphas_fade_back_in_time_by_age():
    alphas = plots.history_alphas(5, history_steps=20)
    assert np.all(np.diff(alphas) > 0), "oldest first, so opacity must rise toward now"
    assert alphas[-1] == pytest.approx(plots.HISTORY_ALPHA)
    assert alphas[0] == pytest.approx(plots.HISTORY_ALPHA * (1 - 4 / 20))
    assert plots.history_alphas(20, 20)[0] > 0


def test_model_colours_keep_the_paper_colours_and_give_others_distinct_ones():
    colours = plots.model_colours(["baseline", "placebo", "unpredictability", "sigma"])
    assert colours["baseline"] == "tab:red" and colours["unpredictability"] == "tab:green"
    used = {mcolors.to_hex(c) for c in plots.COLOURS.values()}
    spare = {mcolors.to_hex(colours["placebo"]), mcolors.to_hex(colours["sigma"])}
    assert len(spare) == 2 and not spare & used


# --------------------------------------------------------------------------- snapshot


def test_snapshot_draws_each_present_car_once_in_its_colour(scene, plans):
    fig = plots.plot_snapshot(scene, 0, plans, step=22)
    ax = fig.axes[0]
    assert len(ax.patches) == 1 + len(plans) + M
    faces = {p.get_gid(): _rgb(p.get_facecolor()) for p in ax.patches}
    assert faces["car:human"] == _rgb("tab:blue")
    assert faces["car:baseline"] == _rgb("tab:red")
    assert faces["car:unpredictability"] == _rgb("tab:green")
    assert faces[f"car:neighbour:{NEIGHBOUR_SLOTS[ERRATIC]}"] == _rgb("tab:orange")
    for slot in set(range(M)) - {ERRATIC}:
        assert faces[f"car:neighbour:{NEIGHBOUR_SLOTS[slot]}"] == _rgb("tab:gray")
    (label,) = _by_gid(ax.texts, "label:z")
    assert label.get_text() == f"z = {1.5 + 0.01 * 22:.2f} m"
    assert "t = 2.2 s" in ax.get_title()
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "human",
        "baseline",
        "unpredictability",
        "neighbour",
        "most unpredictable",
    ]


def test_snapshot_places_cars_at_their_states_with_travel_right_and_right_side_down(scene, plans):
    step = 50
    fig = plots.plot_snapshot(scene, 0, plans, step=step)
    ax = fig.axes[0]
    cars = {p.get_gid(): p for p in ax.patches}
    x, y, psi = scene.ego_states[0, step].tolist()
    human = cars["car:human"].get_xy()[:4]  # (4, 2) plot coordinates (y, x)
    np.testing.assert_allclose(human.mean(axis=0), [y, x], atol=1e-9)
    np.testing.assert_allclose(human, plots.car_corners(x, y, psi)[:, ::-1], atol=1e-9)
    nx, ny = scene.neighbour_pos[0, 3, step].tolist()
    neighbour = cars[f"car:neighbour:{NEIGHBOUR_SLOTS[3]}"].get_xy()[:4]
    np.testing.assert_allclose(neighbour.mean(axis=0), [ny, nx], atol=1e-9)
    # Neighbours drive straight along +y: their long side is horizontal.
    np.testing.assert_allclose(np.ptp(neighbour, axis=0), [4.5, 1.8], atol=1e-6)
    # Travel to the right; a point further right of travel (larger x) is lower on screen.
    fig.draw_without_rendering()
    left, right = ax.transData.transform([(y, -LANE), (y, 0.0)])
    assert right[1] < left[1]
    assert ax.transData.transform((y + 10, x))[0] > ax.transData.transform((y, x))[0]
    assert ax.get_xlim() == pytest.approx((y - 30.0, y + 60.0))
    assert ax.get_aspect() == 1.0


def test_snapshot_lane_lines_are_dashed_centrelines_and_solid_boundaries(scene, plans):
    ax = plots.plot_snapshot(scene, 0, plans, step=0).axes[0]
    centres = _by_gid(ax.lines, "lane:centreline")
    bounds = _by_gid(ax.lines, "lane:boundary")
    assert len(centres) == 2 and len(bounds) == 3
    assert all(line.get_linestyle() == "--" for line in centres)
    assert all(line.get_linestyle() == "-" for line in bounds)
    a, b = scene.target_line[0].tolist()
    ys, xs = centres[1].get_data()
    np.testing.assert_allclose(xs, a + b * np.asarray(ys))
    # Boundaries at centreline +- w/2: origin x = 0 at +w/2 (right), target at a - w/2.
    w = float(scene.lane_width[0])
    ys, outer_origin = bounds[0].get_data()
    np.testing.assert_allclose(outer_origin, w / 2)
    ys, outer_target = bounds[2].get_data()
    np.testing.assert_allclose(outer_target, a + b * np.asarray(ys) - w / 2)


def test_snapshot_history_fades_back_in_time(scene, plans):
    ax = plots.plot_snapshot(scene, 0, plans, step=32, history_steps=20).axes[0]
    (history,) = _by_gid(ax.collections, "history:human")
    assert isinstance(history, LineCollection)
    alphas = history.get_colors()[:, 3]
    assert len(alphas) == 20 and np.all(np.diff(alphas) > 0)
    segments = history.get_segments()
    np.testing.assert_allclose(segments[-1][1], scene.ego_states[0, 32, [1, 0]].numpy())
    np.testing.assert_allclose(segments[0][0], scene.ego_states[0, 12, [1, 0]].numpy())
    early = plots.plot_snapshot(scene, 0, plans, step=5, history_steps=20).axes[0]
    (history,) = _by_gid(early.collections, "history:human")
    assert len(history.get_segments()) == 5
    none_yet = plots.plot_snapshot(scene, 0, plans, step=0).axes[0]
    assert not _by_gid(none_yet.collections, "history:")


def test_snapshot_leaves_out_a_neighbour_missing_at_that_step(scene, plans):
    missing = f"car:neighbour:{NEIGHBOUR_SLOTS[1]}"
    ax = plots.plot_snapshot(scene, 0, plans, step=35).axes[0]
    assert len(ax.patches) == 1 + len(plans) + M - 1
    assert missing not in {p.get_gid() for p in ax.patches}
    # Later its history skips the gap: steps 25..29 and 41..45 are joined, nothing across it.
    ax = plots.plot_snapshot(scene, 0, plans, step=45, history_steps=20).axes[0]
    (history,) = _by_gid(ax.collections, f"history:neighbour:{NEIGHBOUR_SLOTS[1]}")
    assert len(history.get_segments()) == 8
    assert missing in {p.get_gid() for p in ax.patches}


def test_snapshot_of_the_unpredictable_neighbour_missing_has_no_z_label():
    mask = torch.ones(1, M, 11, dtype=torch.bool)
    mask[0, ERRATIC, 5:] = False
    scene = lane_change_batch(n=1, k=10, mask=mask)
    scene = scene.with_z(_z(1, 10) * mask)
    ax = plots.plot_snapshot(scene, 0, {}, step=7).axes[0]
    assert not _by_gid(ax.texts, "label:z")
    assert len(ax.patches) == 1 + M - 1


def test_snapshot_draws_into_a_given_axes_with_a_given_title(scene, plans):
    fig = Figure()
    ax = fig.add_subplot()
    assert plots.plot_snapshot(scene, 1, plans, 10, ax=ax, title="us101 t1 #12") is fig
    assert ax.get_title() == "us101 t1 #12, t = 1.0 s"


def test_snapshot_rejects_bad_steps_plans_and_indices(scene, plans):
    with pytest.raises(ConfigError, match="step 71"):
        plots.plot_snapshot(scene, 0, plans, step=K + 1)
    with pytest.raises(ConfigError, match="index 2"):
        plots.plot_snapshot(scene, 2, plans, step=0)
    with pytest.raises(DataError, match="'baseline'") as err:
        plots.plot_snapshot(scene, 0, {"baseline": plans["baseline"][:, :-1]}, step=0)
    assert err.value.column == "baseline"
    failed = plans["baseline"].clone()
    failed[1, 40] = math.nan
    with pytest.raises(DataError, match="not finite") as err:
        plots.plot_snapshot(scene, 1, {"baseline": failed}, step=0)
    assert err.value.row == 2
    plots.plot_snapshot(scene, 0, {"baseline": failed}, step=0)  # scenario 0 is fine


# --------------------------------------------------------------------------- bands


def test_state_bands_show_mean_and_three_sigma_of_each_state(scene, plans):
    fig = plots.plot_state_bands(scene.ego_states, plans, title="hand t0")
    assert len(fig.axes) == 3
    human = scene.ego_states.numpy()
    mean, std = human.mean(axis=0), human.std(axis=0, ddof=1)
    t = np.arange(K + 1) * 0.1
    for i, ax in enumerate(fig.axes):
        (line,) = _by_gid(ax.lines, "mean:human")
        np.testing.assert_allclose(line.get_xdata(), t)
        np.testing.assert_allclose(line.get_ydata(), mean[:, i])
        assert _rgb(line.get_color()) == _rgb("tab:blue")
        (band,) = _by_gid(ax.collections, "band:human")
        vertices = band.get_paths()[0].vertices
        at_end = vertices[np.isclose(vertices[:, 0], t[-1])][:, 1]
        np.testing.assert_allclose(
            [at_end.min(), at_end.max()],
            [mean[-1, i] - 3 * std[-1, i], mean[-1, i] + 3 * std[-1, i]],
        )
        for name, colour in (("baseline", "tab:red"), ("unpredictability", "tab:green")):
            (line,) = _by_gid(ax.lines, f"mean:{name}")
            assert _rgb(line.get_color()) == _rgb(colour)
            np.testing.assert_allclose(line.get_ydata(), plans[name].numpy().mean(axis=0)[:, i])
    assert fig.get_suptitle().startswith("hand t0")


def test_state_bands_reject_mismatched_or_failed_plans(scene, plans):
    with pytest.raises(DataError, match="'baseline'"):
        plots.plot_state_bands(scene.ego_states, {"baseline": plans["baseline"][:1]})
    failed = plans["unpredictability"].clone()
    failed[1, 3, 2] = math.inf
    with pytest.raises(DataError) as err:
        plots.plot_state_bands(scene.ego_states, {"unpredictability": failed})
    assert (err.value.row, err.value.column) == (2, "unpredictability")
    with pytest.raises(ConfigError, match="role"):
        plots.plot_state_bands(scene.ego_states, {"human": plans["baseline"]})


# --------------------------------------------------------------------------- files


def _only_file(folder: Path) -> Path:
    (path,) = list(folder.iterdir())  # nothing temporary is left behind
    return path


def test_saved_snapshot_and_bands_are_pngs_of_the_figure_size(scene, plans, tmp_path):
    for name, fig in (
        ("snapshot.png", plots.plot_snapshot(scene, 0, plans, step=32)),
        ("bands.png", plots.plot_state_bands(scene.ego_states, plans)),
    ):
        folder = tmp_path / name.removesuffix(".png")
        expected = fig.get_size_inches() * fig.dpi
        path = plots.save_figure(fig, folder / name)
        assert _only_file(folder) == path
        with Image.open(path) as image:
            assert image.format == "PNG"
            # Agg truncates a fractional pixel
            np.testing.assert_allclose(image.size, expected, atol=1.0)


def test_animation_is_a_gif_with_one_frame_per_step(tmp_path):
    k = 12
    scene = _scene(k)
    path = plots.animate_scenario(scene, 0, _plans(scene), tmp_path / "gif" / "scene.gif")
    assert _only_file(tmp_path / "gif") == path
    with Image.open(path) as image:
        assert image.format == "GIF"
        assert image.n_frames == k + 1
        first = np.asarray(image.convert("RGB"))
        image.seek(k)
        last = np.asarray(image.convert("RGB"))
    assert first.shape[1] == int(plots.SNAPSHOT_WIDTH_IN * plots.ANIMATION_DPI)
    assert np.abs(first.astype(int) - last.astype(int)).sum() > 0, "the cars must move"
