"""Batched damped Newton with an exact (autograd) Hessian and Armijo backtracking per row.

See :mod:`unpred.planning.optimisers` for the notation, the stopping test and ``row_indexed``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from unpred.planning.optimisers.line_search import armijo
from unpred.planning.optimisers.result import (
    Evaluator,
    Objective,
    OptimResult,
    Status,
    check_grad_scale,
    final_result,
    update_status,
)
from unpred.utils.errors import ConfigError

Hessian = Callable[..., Tensor]
"""``hessian(x (n, D)[, rows]) -> (n, D, D)``, the Hessian of each row's objective."""


def autograd_hessian(
    objective: Objective, row_indexed: bool = False, rows_per_call: int = 16
) -> Hessian:
    """A Hessian callback for ``objective`` by double backward, all D columns at once.

    Rows are independent, so the D Hessian columns of every row come from D vector-Jacobian
    products of the summed gradient with the unit vectors, batched by ``is_grads_batched``.
    Memory grows with D times the rows of one call, so rows go ``rows_per_call`` at a time
    (only a row-indexed objective can be split; a plain one gets all rows at once).
    Returns ``hessian(x (n, D)[, rows]) -> (n, D, D)``.
    """

    def block(x: Tensor, rows: Tensor | None) -> Tensor:
        x = x.detach().requires_grad_(True)
        with torch.enable_grad():
            f = objective(x, rows) if row_indexed else objective(x)
            (g,) = torch.autograd.grad(f.sum(), x, create_graph=True)
            n, dim = x.shape
            eye = torch.eye(dim, dtype=x.dtype, device=x.device)
            units = eye[:, None, :].expand(dim, n, dim)
            (cols,) = torch.autograd.grad(g, x, grad_outputs=units, is_grads_batched=True)
        # cols[j, n, i] = d g[n, j] / d x[n, i]; symmetrise against round-off
        h = cols.permute(1, 0, 2)
        return 0.5 * (h + h.transpose(1, 2))

    def hessian(x: Tensor, rows: Tensor | None = None) -> Tensor:
        if not row_indexed:
            return block(x, None)
        parts = [
            block(x[i : i + rows_per_call], rows[i : i + rows_per_call])
            for i in range(0, len(x), rows_per_call)
        ]
        return torch.cat(parts)

    return hessian


def damped_cholesky(h: Tensor) -> Tensor:
    """Lower Cholesky factors (n, D, D) of -H + lam I, per row with the smallest lam of 0,
    1e-10 s, 1e-9 s, ... that makes it positive definite (s = max(1, max |diag H|)).

    h (n, D, D): Hessians of functions to maximise, so -H is positive definite near a strict
    maximum and only indefinite rows are shifted. A row still indefinite after the largest
    shift gets sqrt(s) I, which turns a Newton step into steepest ascent scaled by 1/s.
    """
    n, dim, _ = h.shape
    eye = torch.eye(dim, dtype=h.dtype, device=h.device)
    scale = h.diagonal(dim1=1, dim2=2).abs().amax(-1).clamp_min(1.0)
    lam = torch.zeros(n, dtype=h.dtype, device=h.device)
    out = torch.empty_like(h)
    todo = torch.ones(n, dtype=torch.bool, device=h.device)
    for k in range(25):
        idx = torch.nonzero(todo).flatten()
        chol, info = torch.linalg.cholesky_ex(-h[idx] + lam[idx, None, None] * eye)
        good = info == 0
        out[idx[good]] = chol[good]
        todo[idx[good]] = False
        if not todo.any():
            break
        lam[todo] = scale[todo] * 10.0 ** (k - 10)
    out[todo] = eye * scale[todo, None, None].sqrt()
    return out


def _damped_newton_direction(g: Tensor, h: Tensor) -> Tensor:
    """Solve (-H + lam I) p = g per row with the damping of :func:`damped_cholesky`;
    g (n, D), h (n, D, D)."""
    return torch.cholesky_solve(g[..., None], damped_cholesky(h))[..., 0]


def newton_maximise(
    objective: Objective,
    x0: Tensor,
    hessian: Hessian | None = None,
    *,
    max_iter: int = 100,
    grad_tol: float = 1e-6,
    max_line_search: int = 30,
    row_indexed: bool = False,
    grad_scale: Tensor | None = None,
) -> OptimResult:
    """Maximise each row by damped Newton steps with Armijo backtracking.

    Meant for concave (or locally concave) problems: where -H is not positive definite it is
    shifted by a multiple of the identity until it is. ``hessian`` defaults to
    :func:`autograd_hessian`. Same result type and stopping test (``grad_scale``) as
    :func:`lbfgs_maximise`.
    """
    if max_iter < 0:
        raise ConfigError(f"max_iter must be >= 0, got {max_iter}")
    hessian = hessian or autograd_hessian(objective, row_indexed)
    x = x0.detach().to(torch.float64).clone()
    grad_scale = check_grad_scale(grad_scale, x)
    n, _ = x.shape
    dev = x.device
    ev = Evaluator(objective, n, row_indexed, dev)
    all_rows = torch.arange(n, device=dev)
    f, g = ev(x, all_rows, x)
    f, g = -f, -g
    iterations = torch.zeros(n, dtype=torch.long, device=dev)
    status = torch.full((n,), int(Status.RUNNING), dtype=torch.long, device=dev)
    value_history = torch.full((n, max_iter + 1), math.nan, dtype=x.dtype, device=dev)
    value_history[:, 0] = -f
    update_status(status, all_rows, f, g, grad_tol, iterations, max_iter, grad_scale)

    for _ in range(max_iter):
        rows = torch.nonzero(status == Status.RUNNING).flatten()
        if rows.numel() == 0:
            break
        xr, fr, gr = x[rows], f[rows], g[rows]
        h = hessian(xr, rows) if row_indexed else hessian(x)[rows]
        d = _damped_newton_direction(-gr, h)  # ascent direction of f = descent of F
        gtd = (gr * d).sum(-1)

        def evaluate(x_sub: Tensor, sub: Tensor, rows=rows) -> tuple[Tensor, Tensor]:
            fs, gs = ev(x_sub, rows[sub], x)
            return -fs, -gs

        ls = armijo(evaluate, xr, fr, gr, d, gtd, torch.ones_like(gtd), max_line_search)
        status[rows[~ls.ok]] = int(Status.LINE_SEARCH_FAILED)
        moved = rows[ls.ok]
        if moved.numel():
            x[moved] = xr[ls.ok] + ls.t[ls.ok, None] * d[ls.ok]
            f[moved] = ls.f[ls.ok]
            g[moved] = ls.g[ls.ok]
            iterations[moved] += 1
            value_history[moved, iterations[moved]] = -f[moved]
            update_status(
                status, moved, f[moved], g[moved], grad_tol, iterations, max_iter, grad_scale
            )
    return final_result(
        x, -f, -g, iterations, ev.evaluations, status, value_history, grad_tol, grad_scale
    )
