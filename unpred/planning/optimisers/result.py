"""What every batched optimiser shares: status codes, the result, the per-row evaluator.

The optimisers minimise F = -f internally; the helpers here that take (f, g) work on either
sign, since they only look at magnitudes and finiteness.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import torch
from torch import Tensor

from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)

Objective = Callable[..., Tensor]
"""``objective(x (n, D)) -> (n,)`` or, with ``row_indexed``, ``objective(x, rows) -> (n,)``."""


class Status(IntEnum):
    """Why a row stopped."""

    CONVERGED = 0
    MAX_ITER = 1
    LINE_SEARCH_FAILED = 2
    NON_FINITE = 3
    RUNNING = 4


_MESSAGES = {
    Status.CONVERGED: "relative gradient below tolerance",
    Status.MAX_ITER: "maximum number of iterations reached",
    Status.LINE_SEARCH_FAILED: "line search found no increase along steepest ascent",
    Status.NON_FINITE: "objective or gradient is not finite",
    Status.RUNNING: "still running",
}


@dataclass
class OptimResult:
    """Per-row outcome of a batched maximisation; every tensor field is batched over N rows.

    - x: (N, D) the final point of each row
    - value: (N,) f(x)
    - grad_norm: (N,) |grad f(x)|_inf
    - relative_grad: (N,) grad_norm / max(1, |value|)
    - iterations: (N,) int64 accepted steps
    - evaluations: (N,) int64 objective evaluations spent on the row
    - converged: (N,) bool, scaled_grad <= grad_tol
    - status: (N,) int64 :class:`Status` codes
    - value_history: (N, max_iter + 1) f after 0, 1, ... iterations; NaN after the row stopped
    - scaled_grad: (N,) grad_norm / the row's gradient scale, the quantity tested against
      grad_tol (equal to relative_grad when no ``grad_scale`` was given)
    """

    x: Tensor
    value: Tensor
    grad_norm: Tensor
    relative_grad: Tensor
    iterations: Tensor
    evaluations: Tensor
    converged: Tensor
    status: Tensor
    value_history: Tensor
    scaled_grad: Tensor

    @property
    def message(self) -> list[str]:
        """One human-readable reason per row."""
        return [_MESSAGES[Status(int(s))] for s in self.status.tolist()]


class Evaluator:
    """Evaluates f and grad f on a subset of rows, counting evaluations per row."""

    def __init__(self, objective: Objective, n: int, row_indexed: bool, device: torch.device):
        self.objective = objective
        self.row_indexed = row_indexed
        self.evaluations = torch.zeros(n, dtype=torch.long, device=device)

    def __call__(self, x: Tensor, rows: Tensor, base: Tensor) -> tuple[Tensor, Tensor]:
        """f (n,), grad f (n, D) at x (n, D) of ``rows`` (n,); ``base`` (N, D) fills the rest."""
        self.evaluations[rows] += 1
        if self.row_indexed:
            f, g = _value_and_grad(lambda z: self.objective(z, rows), x)
            return f, g
        full = base.detach().clone()
        full[rows] = x
        f, g = _value_and_grad(self.objective, full)
        return f[rows], g[rows]


def _value_and_grad(objective: Callable[[Tensor], Tensor], x: Tensor) -> tuple[Tensor, Tensor]:
    x = x.detach().requires_grad_(True)
    with torch.enable_grad():
        f = objective(x)
        if f.shape != x.shape[:1]:
            raise ConfigError(f"objective returned shape {tuple(f.shape)}, expected ({len(x)},)")
        (g,) = torch.autograd.grad(f.sum(), x, allow_unused=True)
    if g is None:  # the objective does not depend on x at all
        g = torch.zeros_like(x)
    return f.detach(), g.detach()


def relative_grad(f: Tensor, g: Tensor) -> Tensor:
    """|g|_inf / max(1, |f|) per row: f (n,), g (n, D) -> (n,)."""
    return g.abs().amax(dim=-1) / f.abs().clamp_min(1.0)


def scaled_grad(f: Tensor, g: Tensor, scale: Tensor | None) -> Tensor:
    """|g|_inf / scale per row, the stopping test's quantity: f (n,), g (n, D), scale (n,) or
    None for the relative test's max(1, |f|) -> (n,)."""
    if scale is None:
        return relative_grad(f, g)
    return g.abs().amax(dim=-1) / scale


def check_grad_scale(grad_scale: Tensor | None, x: Tensor) -> Tensor | None:
    """``grad_scale`` as float64 (N,) on x's device after checking that it is positive."""
    if grad_scale is None:
        return None
    scale = grad_scale.detach().to(x)
    if tuple(scale.shape) != (len(x),) or not bool((scale > 0).all()):
        raise ConfigError(f"grad_scale must be ({len(x)},) and positive, got {tuple(scale.shape)}")
    return scale


def update_status(
    status: Tensor,
    rows: Tensor,
    f: Tensor,
    g: Tensor,
    grad_tol: float,
    iterations: Tensor,
    max_iter: int,
    grad_scale: Tensor | None = None,
) -> None:
    """Set the status of ``rows`` from F (n,), grad F (n, D) at their current points;
    ``grad_scale`` (N,) of all rows, or None for the relative test."""
    finite = torch.isfinite(f) & torch.isfinite(g).all(dim=-1)
    scale = None if grad_scale is None else grad_scale[rows]
    done = scaled_grad(f, g, scale) <= grad_tol
    code = torch.full_like(rows, int(Status.RUNNING))
    code = torch.where(iterations[rows] >= max_iter, int(Status.MAX_ITER), code)
    code = torch.where(done, int(Status.CONVERGED), code)
    code = torch.where(finite, code, int(Status.NON_FINITE))
    status[rows] = code


def final_result(
    x: Tensor,
    f: Tensor,
    g: Tensor,
    iterations: Tensor,
    evaluations: Tensor,
    status: Tensor,
    value_history: Tensor,
    grad_tol: float,
    grad_scale: Tensor | None = None,
) -> OptimResult:
    """The :class:`OptimResult` of f (N,), grad f (N, D) at x (N, D); rows still running are
    marked ``Status.MAX_ITER``."""
    rel = relative_grad(f, g)
    status = torch.where(status == Status.RUNNING, int(Status.MAX_ITER), status)
    result = OptimResult(
        x=x,
        value=f,
        grad_norm=g.abs().amax(dim=-1),
        relative_grad=rel,
        iterations=iterations,
        evaluations=evaluations,
        converged=status == Status.CONVERGED,
        status=status,
        value_history=value_history,
        scaled_grad=scaled_grad(f, g, grad_scale),
    )
    n_bad = int((~result.converged).sum())
    if n_bad:
        log.info("%d of %d rows did not reach gradient test %.1e", n_bad, len(x), grad_tol)
    return result
