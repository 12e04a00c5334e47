"""Batched L-BFGS: one (s, y) history, two-loop recursion and line search per row.

See :mod:`unpred.planning.optimisers` for the notation, the stopping test and ``row_indexed``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from unpred.planning.optimisers.line_search import armijo, resolve_line_search, strong_wolfe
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

_CURVATURE_EPS = 1e-10  # s.y must exceed this times |s||y| for a pair to enter the history


def _two_loop(g: Tensor, s_hist: Tensor, y_hist: Tensor, rho: Tensor) -> Tensor:
    """Per-row L-BFGS direction -H g by the two-loop recursion (Nocedal & Wright Alg. 7.4).

    g: (n, D); s_hist, y_hist: (n, m, D) with the newest pair at index m-1 and empty slots
    zero; rho: (n, m) 1/(y.s), 0 for empty slots, so empty slots drop out of both loops.
    Rows without history get the steepest-descent direction -g.
    """
    m = s_hist.shape[1]
    q = g.clone()
    alphas = []
    for j in range(m - 1, -1, -1):
        a = rho[:, j] * (s_hist[:, j] * q).sum(-1)
        q = q - a[:, None] * y_hist[:, j]
        alphas.append(a)
    yy = (y_hist[:, -1] * y_hist[:, -1]).sum(-1)
    has = rho[:, -1] > 0
    gamma = torch.where(has, 1.0 / (rho[:, -1] * yy.clamp_min(1e-300)), torch.ones_like(yy))
    r = gamma[:, None] * q
    for j, a in zip(range(m), reversed(alphas), strict=True):
        b = rho[:, j] * (y_hist[:, j] * r).sum(-1)
        r = r + (a - b)[:, None] * s_hist[:, j]
    return -r


def lbfgs_maximise(
    objective: Objective,
    x0: Tensor,
    *,
    max_iter: int = 500,
    history: int = 10,
    grad_tol: float = 1e-6,
    line_search: str = "strong_wolfe",
    max_line_search: int = 25,
    row_indexed: bool = False,
    grad_scale: Tensor | None = None,
) -> OptimResult:
    """Maximise each row of ``objective`` independently by L-BFGS.

    x0: (N, D) starts (cast to float64; the device is taken from it). ``history`` is the
    number of (s, y) pairs each row keeps. A row whose L-BFGS direction finds no acceptable
    step drops its history and retries along steepest ascent; if that fails too it stops with
    ``Status.LINE_SEARCH_FAILED``. See the package docstring for ``row_indexed`` and for
    ``grad_scale`` (N,), the per-row scale of the stopping test (None: max(1, |f|)).
    """
    line_search = resolve_line_search(line_search)
    if history < 1 or max_iter < 0:
        raise ConfigError(f"history must be >= 1 and max_iter >= 0, got {history}, {max_iter}")
    search = strong_wolfe if line_search == "strong_wolfe" else armijo
    x = x0.detach().to(torch.float64).clone()
    grad_scale = check_grad_scale(grad_scale, x)
    n, dim = x.shape
    dev = x.device
    ev = Evaluator(objective, n, row_indexed, dev)
    all_rows = torch.arange(n, device=dev)
    # internally minimise F = -f
    f, g = ev(x, all_rows, x)
    f, g = -f, -g
    s_hist = torch.zeros(n, history, dim, dtype=x.dtype, device=dev)
    y_hist = torch.zeros_like(s_hist)
    rho = torch.zeros(n, history, dtype=x.dtype, device=dev)
    iterations = torch.zeros(n, dtype=torch.long, device=dev)
    status = torch.full((n,), int(Status.RUNNING), dtype=torch.long, device=dev)
    value_history = torch.full((n, max_iter + 1), math.nan, dtype=x.dtype, device=dev)
    value_history[:, 0] = -f
    update_status(status, all_rows, f, g, grad_tol, iterations, max_iter, grad_scale)

    # a failed search costs a loop pass without a step, so allow one retry per iteration
    for _ in range(2 * max_iter):
        rows = torch.nonzero(status == Status.RUNNING).flatten()
        if rows.numel() == 0:
            break
        xr, fr, gr = x[rows], f[rows], g[rows]
        d = _two_loop(gr, s_hist[rows], y_hist[rows], rho[rows])
        gtd = (gr * d).sum(-1)
        # numerically not a descent direction: restart that row from steepest descent
        restart = ~(gtd < 0)
        if restart.any():
            _clear_history(rows[restart], s_hist, y_hist, rho)
            d = torch.where(restart[:, None], -gr, d)
            gtd = torch.where(restart, -(gr * gr).sum(-1), gtd)
        fresh = rho[rows, -1] == 0
        t0 = torch.where(fresh, (1.0 / d.norm(dim=-1)).clamp(max=1.0), torch.ones_like(gtd))

        def evaluate(x_sub: Tensor, sub: Tensor, rows=rows) -> tuple[Tensor, Tensor]:
            fs, gs = ev(x_sub, rows[sub], x)
            return -fs, -gs

        ls = search(evaluate, xr, fr, gr, d, gtd, t0, max_line_search)
        _handle_failures(rows, ls.ok, fresh, status, s_hist, y_hist, rho)
        moved = rows[ls.ok]
        if moved.numel():
            s = ls.t[ls.ok, None] * d[ls.ok]
            y = ls.g[ls.ok] - gr[ls.ok]
            x[moved] = xr[ls.ok] + s
            f[moved] = ls.f[ls.ok]
            g[moved] = ls.g[ls.ok]
            iterations[moved] += 1
            _push_pair(moved, s, y, s_hist, y_hist, rho)
            value_history[moved, iterations[moved]] = -f[moved]
            update_status(
                status, moved, f[moved], g[moved], grad_tol, iterations, max_iter, grad_scale
            )
    return final_result(
        x, -f, -g, iterations, ev.evaluations, status, value_history, grad_tol, grad_scale
    )


def _clear_history(rows: Tensor, s_hist: Tensor, y_hist: Tensor, rho: Tensor) -> None:
    s_hist[rows] = 0.0
    y_hist[rows] = 0.0
    rho[rows] = 0.0


def _push_pair(
    rows: Tensor, s: Tensor, y: Tensor, s_hist: Tensor, y_hist: Tensor, rho: Tensor
) -> None:
    """Append (s, y) (n, D) to the histories of ``rows`` where the curvature condition holds."""
    ys = (y * s).sum(-1)
    keep = ys > _CURVATURE_EPS * y.norm(dim=-1) * s.norm(dim=-1)
    r = rows[keep]
    if r.numel() == 0:
        return
    s_hist[r] = torch.cat([s_hist[r, 1:], s[keep, None]], dim=1)
    y_hist[r] = torch.cat([y_hist[r, 1:], y[keep, None]], dim=1)
    rho[r] = torch.cat([rho[r, 1:], (1.0 / ys[keep])[:, None]], dim=1)


def _handle_failures(
    rows: Tensor,
    ok: Tensor,
    fresh: Tensor,
    status: Tensor,
    s_hist: Tensor,
    y_hist: Tensor,
    rho: Tensor,
) -> None:
    """Rows whose search failed: retry with steepest descent once, then stop."""
    failed = ~ok
    retry = rows[failed & ~fresh]
    if retry.numel():
        _clear_history(retry, s_hist, y_hist, rho)
    status[rows[failed & fresh]] = int(Status.LINE_SEARCH_FAILED)
