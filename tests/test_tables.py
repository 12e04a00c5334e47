"""Tables I/II on hand-computed numbers: the DataFrame, the paper's cells, and the files."""

import math

import pandas as pd
import pytest
import torch

from unpred.evaluation.tables import (
    COLUMNS,
    format_console,
    format_markdown,
    results_table,
    write_table,
)
from unpred.utils.errors import DataError


def t(values):
    return torch.tensor(values, dtype=torch.float64)


# A: w = 1, 2, 3 (mean 2, std 1); w+ = 1, 1, 2 (mean 4/3, std sqrt(1/3)); imp (2 - 4/3)/2 = 33.3 %
# B: w = 4, 6 (mean 5, std sqrt 2);  w+ = 3, 5 (mean 4, std sqrt 2);       imp 20 %
# pooled w = 1, 2, 3, 4, 6: mean 3.2, squared deviations sum 14.8 -> std sqrt(14.8 / 4)
# pooled w+ = 1, 1, 2, 3, 5: mean 2.4, squared deviations sum 11.2 -> std sqrt(11.2 / 4)
# weighted improvement (3 * 100/3 + 2 * 20) / 5 = 28 %; of the pooled means (3.2 - 2.4)/3.2 = 25 %
PER_DATASET = {
    "us101 t0": (t([1.0, 2.0, 3.0]), t([1.0, 1.0, 2.0])),
    "highD": (t([4.0, 6.0]), t([3.0, 5.0])),
}
EXPECTED = [
    ["us101 t0", 3, 2.0, 1.0, 4 / 3, math.sqrt(1 / 3), 100 / 3],
    ["highD", 2, 5.0, math.sqrt(2), 4.0, math.sqrt(2), 20.0],
    ["weighted average", 5, 3.2, math.sqrt(3.7), 2.4, math.sqrt(2.8), 28.0],
]


@pytest.fixture
def table():
    return results_table(PER_DATASET)


def test_results_table_by_hand(table):
    assert list(table.columns) == list(COLUMNS)
    assert table["dataset"].tolist() == [row[0] for row in EXPECTED]
    assert table["n"].tolist() == [row[1] for row in EXPECTED]
    for got, want in zip(table.itertuples(index=False), EXPECTED, strict=True):
        assert list(got)[2:] == pytest.approx(want[2:], rel=1e-12)
    assert table.attrs["pooled_improvement_pct"] == pytest.approx(25.0)


def test_results_table_keeps_the_given_order():
    reordered = results_table({k: PER_DATASET[k] for k in ["highD", "us101 t0"]})
    assert reordered["dataset"].tolist() == ["highD", "us101 t0", "weighted average"]


def test_markdown_cells_in_the_papers_layout(table):
    text = format_markdown(table, "Table I: training sets")
    lines = text.splitlines()
    assert lines[0] == "### Table I: training sets"
    assert lines[2] == "| Highway | # Traj. | MEE_w | MEE_w+ | % Imp |"
    assert lines[4] == "| us101 t0 | 3 | 2.00 ± 1.00 | 1.33 ± 0.58 | 33.33 % |"
    assert lines[5] == "| highD | 2 | 5.00 ± 1.41 | 4.00 ± 1.41 | 20.00 % |"
    assert lines[6] == "| weighted average | 5 | 3.20 ± 1.92 | 2.40 ± 1.67 | 28.00 % |"
    assert "improvement of its pooled means is 25.00 %." in text


def test_papers_table_ii_cells_and_weighted_improvement():
    """Trajectories with exactly the paper's per-dataset means and stds (Table II, test)."""
    paper = {
        "i80 t0": (23, 3.21, 2.47, 3.08, 2.46),
        "i80 t1": (40, 4.43, 2.78, 4.38, 2.83),
        "i80 t2": (27, 3.63, 2.21, 3.54, 2.12),
        "us101 t0": (20, 5.50, 2.82, 4.85, 2.13),
        "us101 t1": (22, 6.12, 4.93, 5.27, 4.06),
        "us101 t2": (23, 3.81, 1.56, 3.51, 2.63),
        "highD": (8, 4.39, 2.31, 4.13, 2.25),
    }
    gen = torch.Generator().manual_seed(0)

    def sample(n, mean, std):
        z = torch.randn(n, generator=gen, dtype=torch.float64)
        return mean + std * (z - z.mean()) / z.std()

    table = results_table(
        {k: (sample(n, mw, sw), sample(n, mp, sp)) for k, (n, mw, sw, mp, sp) in paper.items()}
    )
    rows = format_markdown(table, "Table II").splitlines()[4:12]
    assert rows[0] == "| i80 t0 | 23 | 3.21 ± 2.47 | 3.08 ± 2.46 | 4.05 % |"
    assert rows[4].startswith("| us101 t1 | 22 | 6.12 ± 4.93 | 5.27 ± 4.06 |")
    assert rows[7].startswith("| weighted average | 163 |")
    # the paper reports 5.86 % from unrounded means; its rounded ones give 6.0 %
    assert table["improvement_pct"].iloc[-1] == pytest.approx(6.0, abs=0.05)


def test_console_lists_every_row_and_the_model_names(table):
    text = format_console(table, "Table I")
    assert text.startswith("Table I\n")
    assert "MEE_w (baseline)" in text and "MEE_w+ (unpredictability)" in text
    body = [line for line in text.splitlines() if "±" in line]
    assert [line.split()[0] for line in body] == ["us101", "highD", "weighted"]
    assert body[-1].endswith("28.00 %")


def test_write_table_round_trips_through_csv(table, tmp_path):
    paths = write_table(table, tmp_path / "tables" / "train.v1", "Table I")
    assert paths == {"md": tmp_path / "tables/train.v1.md", "csv": tmp_path / "tables/train.v1.csv"}
    assert paths["md"].read_text(encoding="utf-8") == format_markdown(table, "Table I")
    back = pd.read_csv(paths["csv"])
    pd.testing.assert_frame_equal(back, table, check_dtype=False)
    # the CSV alone is enough to print the same cells again
    assert (
        format_markdown(back, "T").splitlines()[4:7]
        == format_markdown(table, "T").splitlines()[4:7]
    )


def test_empty_dataset_shows_a_dash_and_is_left_out_of_the_average():
    table = results_table({**PER_DATASET, "i80 t2": (t([]), t([]))})
    lines = format_markdown(table, "T").splitlines()
    assert lines[6] == "| i80 t2 | 0 | – | – | – |"
    assert table["mee_w_mean"].iloc[-1] == pytest.approx(3.2)


def test_bad_input_is_named():
    with pytest.raises(DataError, match="no datasets"):
        results_table({})
    with pytest.raises(DataError, match="highD") as err:
        results_table({"highD": (t([1.0, 2.0]), t([1.0]))})
    with pytest.raises(DataError, match="row 2") as err:
        results_table({"highD": (t([1.0, 2.0]), t([1.0, math.nan]))})
    assert err.value.column == "highD unpredictability"
    with pytest.raises(DataError, match="last row"):
        results_table({"weighted average": PER_DATASET["highD"]})
    with pytest.raises(DataError, match="two rewards"):
        results_table(PER_DATASET, models=("baseline",))
    with pytest.raises(DataError, match="columns"):
        format_markdown(pd.DataFrame({"dataset": ["x"]}), "T")


def test_control_models_add_columns_by_hand():
    # control c: A: 2, 2, 2 (mean 2, imp 0 %), B: 5, 5 (mean 5, imp 0 %); pooled mean 3.2
    per_dataset = {
        name: {"baseline": w, "unpredictability": p, "placebo": w.clone().fill_(w.mean())}
        for name, (w, p) in PER_DATASET.items()
    }
    table = results_table(per_dataset, ("baseline", "unpredictability", "placebo"))
    assert list(table.columns[: len(COLUMNS)]) == list(COLUMNS)
    assert table["mee_placebo_mean"].tolist() == pytest.approx([2.0, 5.0, 3.2])
    assert table["mee_placebo_std"].tolist()[:2] == pytest.approx([0.0, 0.0])
    assert table["improvement_placebo_pct"].tolist() == pytest.approx([0.0, 0.0, 0.0])
    # The paper's columns are those of the two-model table.
    pd.testing.assert_frame_equal(table.loc[:, list(COLUMNS)], results_table(PER_DATASET))
    text = format_markdown(table, "T")
    assert "| MEE (placebo) | % Imp (placebo) |" in text
    assert "| us101 t0 | 3 | 2.00 ± 1.00 | 1.33 ± 0.58 | 33.33 % | 2.00 ± 0.00 | 0.00 % |" in text
    assert "MEE_w+ (unpredictability)" in format_console(table, "T")
    with pytest.raises(DataError, match="no MEE of the models"):
        results_table(per_dataset, ("baseline", "unpredictability", "sigma"))
    with pytest.raises(DataError, match="mapping form"):
        results_table(PER_DATASET, ("baseline", "unpredictability", "placebo"))
