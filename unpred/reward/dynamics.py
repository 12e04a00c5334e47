"""Kinematic unicycle of the ego car, discretised by forward Euler (docs/method/conventions.md).

Notation: state x = (x, y, psi) [3] (lateral, longitudinal position in metres, heading in
radians from +x), action u = (v, omega) [2] (speed in m/s, turn rate in rad/s), K steps of
dt = 0.1 s. Action u_k moves x_k to x_{k+1}:

    x_{k+1} = x_k + dt v_k cos(psi_k)
    y_{k+1} = y_k + dt v_k sin(psi_k)
    psi_{k+1} = psi_k + dt omega_k

so psi_k = psi_0 + dt sum_{l<k} omega_l and the positions are cumulative sums of
dt v_i (cos, sin)(psi_i). The rollout is written with cumulative sums (no Python loop over k),
which keeps it fast, batched and differentiable by autograd and torch.func.
"""

from __future__ import annotations

import torch

from unpred.data.tracks import DT


def rollout(x0: torch.Tensor, actions: torch.Tensor, dt: float = DT) -> torch.Tensor:
    """States x_1..x_K reached from ``x0`` by ``actions``.

    Args:
        x0: (N, 3) initial states (x, y, psi); any further leading dims are batched too.
        actions: (N, K, 2) actions (v, omega).
        dt: time step in seconds.

    Returns:
        (N, K, 3) states x_1..x_K, in the dtype and on the device of the inputs.
    """
    assert x0.shape[-1] == 3, f"x0 must end in 3 (x, y, psi), got {tuple(x0.shape)}"
    assert actions.shape[-1] == 2, f"actions must end in 2 (v, omega), got {tuple(actions.shape)}"
    assert actions.shape[:-2] == x0.shape[:-1], (tuple(x0.shape), tuple(actions.shape))
    v, omega = actions[..., 0], actions[..., 1]
    psi0 = x0[..., 2:3]
    psi_next = psi0 + dt * torch.cumsum(omega, dim=-1)  # psi_1..psi_K
    psi_now = torch.cat([psi0, psi_next[..., :-1]], dim=-1)  # psi_0..psi_{K-1}
    x = x0[..., 0:1] + dt * torch.cumsum(v * torch.cos(psi_now), dim=-1)
    y = x0[..., 1:2] + dt * torch.cumsum(v * torch.sin(psi_now), dim=-1)
    return torch.stack([x, y, psi_next], dim=-1)
