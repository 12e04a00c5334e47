"""Batched L-BFGS: one (s, y) history, two-loop recursion and line search per row.

See :mod:`unpred.planning.optimisers` for the notation, the stopping test and ``row_indexed``.

Preconditioning (``hessian``): plain L-BFGS starts every row from the scaled identity H0 =
gamma I, and on a badly conditioned row its ten pairs never learn the spread of curvatures, so
it crawls (hundreds of iterations on a lane change, as scipy's L-BFGS-B does). Given a Hessian
callback, each row that has made ``precondition_after`` iterations takes its exact Hessian,
shifted to be negative definite (:func:`.newton.damped_cholesky`), as H0 = (-H + lam I)^-1:
the next direction is the damped Newton step, and the (s, y) pairs gathered after it correct
the metric as H changes along the path; it is recomputed every ``precondition_every``
iterations (0: once). One Hessian costs tens of gradients, but the rows then converge in a
few to a few tens of iterations instead of hundreds.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from unpred.planning.optimisers.line_search import armijo, resolve_line_search, strong_wolfe
from unpred.planning.optimisers.newton import Hessian, damped_cholesky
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


def _two_loop(
    g: Tensor,
    s_hist: Tensor,
    y_hist: Tensor,
    rho: Tensor,
    metric: Tensor | None = None,
    chol: Tensor | None = None,
) -> Tensor:
    """Per-row L-BFGS direction -H g by the two-loop recursion (Nocedal & Wright Alg. 7.4).

    g: (n, D); s_hist, y_hist: (n, m, D) with the newest pair at index m-1 and empty slots
    zero; rho: (n, m) 1/(y.s), 0 for empty slots, so empty slots drop out of both loops.
    H0 is gamma I, or (L L^T)^-1 on the rows of the mask ``metric`` (n,) with L = ``chol``
    (metric.sum(), D, D). Rows without history get -H0 g (steepest descent without a metric).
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
    if metric is not None and chol is not None and len(chol):
        # H0 = gamma_M M^-1 with gamma_M = s.y / y.M^-1 y of the newest pair (1 on an exact
        # quadratic), the metric's version of gamma: it repairs a badly scaled metric
        both = torch.stack([q[metric], y_hist[metric, -1]], dim=-1)
        solved = torch.cholesky_solve(both, chol)
        y_m = (y_hist[metric, -1] * solved[..., 1]).sum(-1)
        rho_m = rho[metric, -1]
        gamma_m = torch.where(rho_m > 0, 1.0 / (rho_m * y_m.clamp_min(1e-300)), 1.0)
        r[metric] = gamma_m[:, None] * solved[..., 0]
    for j, a in zip(range(m), reversed(alphas), strict=True):
        b = rho[:, j] * (y_hist[:, j] * r).sum(-1)
        r = r + (a - b)[:, None] * s_hist[:, j]
    return -r


class _Metric:
    """Per-row Cholesky factors of the preconditioner H0^-1 = -H + lam I (see the module
    docstring); ``factors`` caches its gather, since the running rows rarely change."""

    def __init__(
        self,
        hessian: Hessian,
        row_indexed: bool,
        after: int,
        every: int,
        n: int,
        x: Tensor,
        factored: bool = False,
    ):
        self.hessian, self.row_indexed, self.after, self.every = hessian, row_indexed, after, every
        self.factored = factored
        self.on = torch.zeros(n, dtype=torch.bool, device=x.device)
        self.at = torch.full((n,), -1, dtype=torch.long, device=x.device)  # -1: never computed
        self.chol: Tensor | None = None
        self._cached: tuple[Tensor, tuple[Tensor, Tensor | None]] | None = None

    def refresh(self, rows: Tensor, x: Tensor, iterations: Tensor) -> Tensor:
        """Compute the metric of the ``rows`` that are due; returns those rows."""
        it, at = iterations[rows], self.at[rows]
        due = (it >= self.after) & ((at < 0) | ((self.every > 0) & (it - at >= self.every)))
        new = rows[due]
        if new.numel() == 0:
            return new
        h = self.hessian(x[new], new) if self.row_indexed else self.hessian(x)[new]
        if self.chol is None:
            self.chol = x.new_zeros(len(x), x.shape[1], x.shape[1])
        self.chol[new] = h if self.factored else damped_cholesky(h)
        self.on[new] = True
        self.at[new] = iterations[new]
        self._cached = None
        return new

    def factors(self, rows: Tensor) -> tuple[Tensor, Tensor | None]:
        """(mask (n,) of the ``rows`` with a metric, their factors (mask.sum(), D, D))."""
        if self._cached is not None and torch.equal(self._cached[0], rows):
            return self._cached[1]
        mask = self.on[rows]
        chol = self.chol[rows[mask]] if self.chol is not None else None
        self._cached = (rows.clone(), (mask, chol))
        return mask, chol

    def drop(self, rows: Tensor) -> None:
        """Rows whose metric step found no increase go on without it (until recomputed)."""
        if rows.numel():
            self.on[rows] = False
            self._cached = None


def lbfgs_maximise(
    objective: Objective,
    x0: Tensor,
    hessian: Hessian | None = None,
    *,
    max_iter: int = 500,
    history: int = 10,
    grad_tol: float = 1e-6,
    line_search: str = "strong_wolfe",
    max_line_search: int = 25,
    row_indexed: bool = False,
    grad_scale: Tensor | None = None,
    precondition_after: int = 0,
    precondition_every: int = 0,
    factored: bool = False,
) -> OptimResult:
    """Maximise each row of ``objective`` independently by L-BFGS.

    x0: (N, D) starts (cast to float64; the device is taken from it). ``history`` is the
    number of (s, y) pairs each row keeps. A row whose L-BFGS direction finds no acceptable
    step drops its history (then its metric) and retries; once it has neither it retries
    along steepest ascent, and if that fails too it stops with ``Status.LINE_SEARCH_FAILED``.
    ``hessian`` (``hessian(x (n, D)[, rows]) -> (n, D, D)``, the Hessian of f), optional:
    precondition each row by its exact Hessian after ``precondition_after`` iterations,
    renewed every ``precondition_every`` (0: once); see the module docstring. ``factored``:
    ``hessian`` returns the metric's lower Cholesky factors L (L L^T = -H + lam I) directly,
    e.g. factors computed once and shared by many rows. See the package
    docstring for ``row_indexed`` and for ``grad_scale`` (N,), the per-row scale of the
    stopping test (None: max(1, |f|)).
    """
    line_search = resolve_line_search(line_search)
    if history < 1 or max_iter < 0:
        raise ConfigError(f"history must be >= 1 and max_iter >= 0, got {history}, {max_iter}")
    if precondition_after < 0 or precondition_every < 0:
        raise ConfigError(
            "precondition_after and precondition_every must be >= 0, got "
            f"{precondition_after}, {precondition_every}"
        )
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
    metric = None
    if hessian is not None:
        metric = _Metric(
            hessian, row_indexed, precondition_after, precondition_every, n, x, factored
        )

    # a failed search costs a loop pass without a step, so allow two retries per iteration
    for _ in range(3 * max_iter):
        rows = torch.nonzero(status == Status.RUNNING).flatten()
        if rows.numel() == 0:
            break
        if metric is not None:
            # a new metric starts a new history: the old pairs were gathered in the old one
            _clear_history(metric.refresh(rows, x, iterations), s_hist, y_hist, rho)
            on, chol = metric.factors(rows)
        else:
            on, chol = torch.zeros_like(rows, dtype=torch.bool), None
        xr, fr, gr = x[rows], f[rows], g[rows]
        d = _two_loop(gr, s_hist[rows], y_hist[rows], rho[rows], on, chol)
        gtd = (gr * d).sum(-1)
        # numerically not a descent direction: restart that row from steepest descent
        restart = ~(gtd < 0)
        if restart.any():
            _clear_history(rows[restart], s_hist, y_hist, rho)
            d = torch.where(restart[:, None], -gr, d)
            gtd = torch.where(restart, -(gr * gr).sum(-1), gtd)
        fresh = rho[rows, -1] == 0
        # without history or metric (or after a restart) the step has the gradient's size, so
        # the first trial moves by at most 1; otherwise it is a quasi-Newton step, of length 1
        plain = (fresh & ~on) | restart
        t0 = torch.where(plain, (1.0 / d.norm(dim=-1)).clamp(max=1.0), torch.ones_like(gtd))

        def evaluate(x_sub: Tensor, sub: Tensor, rows=rows) -> tuple[Tensor, Tensor]:
            fs, gs = ev(x_sub, rows[sub], x)
            return -fs, -gs

        ls = search(evaluate, xr, fr, gr, d, gtd, t0, max_line_search)
        if metric is not None:
            metric.drop(rows[~ls.ok & fresh & on])
        _handle_failures(rows, ls.ok, plain, status, s_hist, y_hist, rho)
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
    """Rows whose search failed: retry without history, then stop where ``fresh`` (rows that
    had neither history nor metric, so that the failed direction was steepest descent)."""
    failed = ~ok
    retry = rows[failed & ~fresh]
    if retry.numel():
        _clear_history(retry, s_hist, y_hist, rho)
    status[rows[failed & fresh]] = int(Status.LINE_SEARCH_FAILED)
