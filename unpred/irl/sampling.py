"""Demonstrations drawn from the Laplace model of a known reward: the IRL known-answer check.

Notation: N scenarios, p features, D flattened actions. For weights theta* (p,) and the
optimum u* (N, D) of each scenario's reward, the Laplace approximation of the max-ent density
is the Gaussian N(u*, A*^-1) with A* = -H(theta*; u*) (N, D, D). Demonstrations drawn from it
and fitted with :func:`unpred.irl.fit_irl` should give theta* back, up to the approximation's
bias (which shrinks as the reward becomes quadratic over the spread of the samples, i.e. as
theta* grows) and sampling noise.

A draw whose Hessian H(theta*) at the drawn actions is not negative definite has no Laplace
likelihood; such draws are redrawn (and counted) rather than handed to the fit.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from unpred.irl.likelihood import combine
from unpred.utils.errors import DataError

log = logging.getLogger(__name__)

Derivatives = Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]
"""``derivatives(index (n,) long, actions (n, D)) -> (G (n, p, D), Hs (n, p, D, D))`` for the
scenarios ``index``."""


@dataclass
class LaplaceSample:
    """actions: (N, D) the draws; G: (N, p, D), Hs: (N, p, D, D) their per-feature
    derivatives; redrawn: how many draws were replaced because H(theta*) was not negative
    definite there; negative_definite: (N,) bool, False only for scenarios still failing after
    ``max_rounds``."""

    actions: Tensor
    G: Tensor
    Hs: Tensor
    redrawn: int
    negative_definite: Tensor


def _negative_definite(theta: Tensor, G: Tensor, Hs: Tensor) -> Tensor:
    _, A = combine(theta, G, Hs)
    return torch.linalg.cholesky_ex(A)[1] == 0


def sample_laplace_demonstrations(
    u_star: Tensor,
    theta_star: Tensor,
    derivatives: Derivatives,
    generator: torch.Generator,
    max_rounds: int = 50,
    at_optimum: tuple[Tensor, Tensor] | None = None,
) -> LaplaceSample:
    """One draw per scenario from N(u*, (-H(theta*; u*))^-1), redrawing non-negative-definite ones.

    Args:
        u_star: (N, D) the optimum of each scenario's reward under theta_star.
        theta_star: (p,) the known weights.
        derivatives: per-feature gradients and Hessians at given actions (see ``Derivatives``).
        generator: the random source (on the device of ``u_star``).
        max_rounds: redraw rounds before giving up on a scenario.
        at_optimum: (G, Hs) at ``u_star`` if the caller has them already; computed otherwise.

    Returns:
        LaplaceSample.
    """
    n, d = u_star.shape
    index = torch.arange(n, device=u_star.device)
    theta_star = theta_star.to(u_star)
    G0, H0 = derivatives(index, u_star) if at_optimum is None else at_optimum
    _, A = combine(theta_star, G0, H0)
    L, info = torch.linalg.cholesky_ex(A)
    if bool((info != 0).any()):
        bad = int(torch.nonzero(info != 0)[0])
        raise DataError(
            "H(theta*) at the optimum is not negative definite: u* is not a strict maximum",
            row=bad + 1,
        )

    def draw(rows: Tensor) -> Tensor:
        eps = torch.randn(len(rows), d, 1, generator=generator, dtype=u_star.dtype,
                          device=u_star.device)  # fmt: skip
        # u = u* + L^-T eps has covariance L^-T L^-1 = A^-1.
        step = torch.linalg.solve_triangular(L[rows].mT, eps, upper=True).squeeze(-1)
        return u_star[rows] + step

    actions = draw(index)
    G, Hs = derivatives(index, actions)
    ok = _negative_definite(theta_star, G, Hs)
    redrawn = 0
    for _ in range(max_rounds):
        rows = torch.nonzero(~ok).flatten()
        if len(rows) == 0:
            break
        redrawn += len(rows)
        actions[rows] = draw(rows)
        G[rows], Hs[rows] = derivatives(rows, actions[rows])
        ok[rows] = _negative_definite(theta_star, G[rows], Hs[rows])
    if redrawn:
        log.info("redrew %d of %d Laplace samples (H(theta*) not negative definite)", redrawn, n)
    return LaplaceSample(actions=actions, G=G, Hs=Hs, redrawn=redrawn, negative_definite=ok)
