"""The unicycle rollout: shapes, hand-computed states, a step-by-step Euler loop, autograd."""

import math

import pytest
import torch

from unpred.reward.dynamics import rollout


def euler_loop(x0: torch.Tensor, actions: torch.Tensor, dt: float) -> torch.Tensor:
    """docs/method/conventions.md step by step: the independent reference for the cumulative-sum
    rollout."""
    state, out = x0.clone(), []
    for k in range(actions.shape[1]):
        v, omega = actions[:, k, 0], actions[:, k, 1]
        x, y, psi = state.unbind(-1)
        state = torch.stack(
            [x + dt * v * torch.cos(psi), y + dt * v * torch.sin(psi), psi + dt * omega], -1
        )
        out.append(state)
    return torch.stack(out, dim=1)


@pytest.mark.parametrize(
    "x0, actions, expected",
    [
        # Heading +x: one step of 10 m/s moves 1 m along x and turns by 0.1 rad, the next step
        # moves along the new heading.
        (
            (1.0, 2.0, 0.0),
            [(10.0, 1.0), (10.0, 0.0)],
            [(2.0, 2.0, 0.1), (2.0 + math.cos(0.1), 2.0 + math.sin(0.1), 0.1)],
        ),
        # Heading +y (psi = pi/2), the scenario convention: driving straight advances y only.
        (
            (0.0, 0.0, math.pi / 2),
            [(20.0, 0.0)] * 3,
            [(0.0, 2.0, math.pi / 2), (0.0, 4.0, math.pi / 2), (0.0, 6.0, math.pi / 2)],
        ),
        # Turning left from +y decreases x on the second step (x grows to the right of travel).
        (
            (0.0, 0.0, math.pi / 2),
            [(10.0, 2.0), (10.0, 0.0)],
            [
                (0.0, 1.0, math.pi / 2 + 0.2),
                (-math.sin(0.2), 1.0 + math.cos(0.2), math.pi / 2 + 0.2),
            ],
        ),
    ],
)
def test_hand_computed(x0, actions, expected):
    out = rollout(
        torch.tensor([x0], dtype=torch.float64), torch.tensor([actions], dtype=torch.float64)
    )
    torch.testing.assert_close(
        out[0], torch.tensor(expected, dtype=torch.float64), rtol=0, atol=1e-12
    )


@pytest.mark.parametrize("n, k, dt", [(1, 1, 0.1), (5, 70, 0.1), (3, 9, 0.04)])
def test_matches_euler_loop(n, k, dt):
    gen = torch.Generator().manual_seed(n * 100 + k)
    x0 = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    actions = torch.randn(n, k, 2, generator=gen, dtype=torch.float64) * torch.tensor([10.0, 0.5])
    out = rollout(x0, actions, dt)
    assert out.shape == (n, k, 3) and out.dtype == torch.float64
    torch.testing.assert_close(out, euler_loop(x0, actions, dt), rtol=0, atol=1e-10)


def test_extra_leading_dims_and_float32():
    x0 = torch.zeros(2, 4, 3)
    actions = torch.ones(2, 4, 6, 2)
    out = rollout(x0, actions)
    assert out.shape == (2, 4, 6, 3) and out.dtype == torch.float32
    torch.testing.assert_close(
        out.reshape(8, 6, 3), rollout(x0.reshape(8, 3), actions.reshape(8, 6, 2))
    )


def test_wrong_shapes_are_refused():
    with pytest.raises(AssertionError):
        rollout(torch.zeros(2, 3), torch.zeros(3, 5, 2))
    with pytest.raises(AssertionError):
        rollout(torch.zeros(2, 2), torch.zeros(2, 5, 2))


def test_gradcheck():
    gen = torch.Generator().manual_seed(3)
    x0 = torch.randn(2, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    actions = torch.randn(2, 4, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rollout, (x0, actions))
    assert torch.autograd.gradgradcheck(rollout, (x0, actions))
