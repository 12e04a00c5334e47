"""MEE and the results-table rows on hand-computed numbers."""

import math

import pytest
import torch

from unpred.evaluation import mean_euclidean_error, table_row, weighted_average_row
from unpred.utils.errors import DataError


def states(points):
    """(N, K+1, 3) from (x, y) lists; the heading is filled with noise it must ignore."""
    xy = torch.tensor(points, dtype=torch.float64)
    psi = torch.rand(xy.shape[:-1], dtype=torch.float64)
    return torch.cat([xy, psi[..., None]], dim=-1)


def test_mee_by_hand():
    plan = states([[[0, 0], [3, 4], [1, 0]], [[1, 1], [1, 1], [1, 1]]])
    human = states([[[0, 0], [0, 0], [1, 1]], [[1, 1], [1, 3], [4, 5]]])
    # row 0: (5 + 1) / 2; row 1: (2 + 5) / 2; x_0 is not counted
    expected = torch.tensor([3.0, 3.5], dtype=torch.float64)
    assert torch.allclose(mean_euclidean_error(plan, human), expected)
    without_x0 = mean_euclidean_error(plan[:, 1:], human[:, 1:], includes_x0=False)
    assert torch.allclose(without_x0, expected)


def test_mee_rejects_misaligned_input():
    plan = states([[[0, 0], [3, 4]], [[0, 0], [1, 1]]])
    moved = plan.clone()
    moved[1, 0, 0] = 0.5
    with pytest.raises(DataError, match="row 2") as err:
        mean_euclidean_error(moved, plan)
    assert err.value.column == "x_0"
    with pytest.raises(DataError, match="shape"):
        mean_euclidean_error(plan, plan[:, 1:])


def test_table_row_by_hand():
    row = table_row("us101 t0", torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 1.0, 1.0]))
    assert row == {
        "dataset": "us101 t0",
        "count": 3,
        "mee_w_mean": 2.0,
        "mee_w_std": 1.0,
        "mee_wplus_mean": 1.0,
        "mee_wplus_std": 0.0,
        "improvement_pct": 50.0,
    }
    single = table_row("highd", torch.tensor([4.0]), torch.tensor([3.0]))
    assert single["mee_w_std"] == 0.0 and single["improvement_pct"] == 25.0
    with pytest.raises(DataError, match="same trajectories"):
        table_row("i80 t1", torch.ones(3), torch.ones(2))


def test_weighted_average_by_hand():
    a = table_row("a", torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 1.0, 1.0]))
    b = table_row("b", torch.tensor([4.0]), torch.tensor([3.0]))
    empty = table_row("c", torch.zeros(0), torch.zeros(0))
    avg = weighted_average_row([a, b, empty])
    assert avg["count"] == 4
    assert avg["mee_w_mean"] == pytest.approx(2.5)  # mean of 1, 2, 3, 4
    assert avg["mee_w_std"] == pytest.approx(math.sqrt(5 / 3))  # std of 1, 2, 3, 4
    assert avg["mee_wplus_mean"] == pytest.approx(1.5)  # mean of 1, 1, 1, 3
    assert avg["mee_wplus_std"] == pytest.approx(1.0)  # std of 1, 1, 1, 3
    assert avg["improvement_pct"] == pytest.approx((3 * 50 + 25) / 4)
    assert avg["pooled_improvement_pct"] == pytest.approx((2.5 - 1.5) / 2.5 * 100)
    with pytest.raises(DataError):
        weighted_average_row([empty])


def test_weighted_average_of_the_papers_table_2():
    counts = [23, 40, 27, 20, 22, 23, 8]
    improvements = [4.11, 1.05, 2.48, 11.78, 13.92, 8.03, 6.05]
    rows = [
        {
            "count": c,
            "mee_w_mean": 1.0,
            "mee_w_std": 0.0,
            "mee_wplus_mean": 1 - i / 100,
            "mee_wplus_std": 0.0,
            "improvement_pct": i,
        }
        for c, i in zip(counts, improvements, strict=True)
    ]
    assert weighted_average_row(rows)["improvement_pct"] == pytest.approx(6.0026, abs=1e-4)
