"""Batched maximisation of N independent smooth objectives: L-BFGS and damped Newton.

Notation: N independent problems (rows), D variables each. An objective maps x (N, D) to
f (N,) where f[n] depends on x[n] only, so per-row gradients come from one backward pass of
``f.sum()``. Everything is float64 on the device of ``x0``.

Each row runs its own optimiser: its own L-BFGS history and two-loop recursion, its own line
search (every row has its own step length and acceptance; the rows still searching are
evaluated together), its own stopping test. A row that has stopped is frozen: its x no longer
changes and, with ``row_indexed=True``, the objective is no longer called on it, so the
cost of an iteration falls as rows converge.

Convergence test (per row, scale-free in the objective's size):
    |grad f(x)|_inf / max(1, |f(x)|) <= grad_tol.

``row_indexed``: when True the objective is called as ``objective(x, rows)`` with x (n, D)
holding only the rows ``rows`` (LongTensor (n,), positions in ``x0``), so it can pick the
per-row data it needs; when False it is called on the full (N, D) matrix with the stopped
rows held where they stopped, and only the wanted rows of its output are used.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import torch
from torch import Tensor

from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)

Objective = Callable[..., Tensor]
"""``objective(x (n, D)) -> (n,)`` or, with ``row_indexed``, ``objective(x, rows) -> (n,)``."""

Hessian = Callable[..., Tensor]
"""``hessian(x (n, D)[, rows]) -> (n, D, D)``, the Hessian of each row's objective."""

LINE_SEARCHES = ("strong_wolfe", "armijo")

_C1 = 1e-4  # sufficient-increase constant of both line searches (Nocedal & Wright 3.1)
_C2 = 0.9  # curvature constant of the strong Wolfe search, the usual quasi-Newton value
_CURVATURE_EPS = 1e-10  # s.y must exceed this times |s||y| for a pair to enter the history
# Objective values closer than this (relative to max(1, |f|)) are treated as equal, since the
# round-off of a sum of many terms is of this order; there the line search judges a step by
# its directional derivative instead (Hager & Zhang's approximate Wolfe conditions).
_VALUE_NOISE = 1e-11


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
    - relative_grad: (N,) grad_norm / max(1, |value|), the quantity tested against grad_tol
    - iterations: (N,) int64 accepted steps
    - evaluations: (N,) int64 objective evaluations spent on the row
    - converged: (N,) bool, relative_grad <= grad_tol
    - status: (N,) int64 :class:`Status` codes
    - value_history: (N, max_iter + 1) f after 0, 1, ... iterations; NaN after the row stopped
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

    @property
    def message(self) -> list[str]:
        """One human-readable reason per row."""
        return [_MESSAGES[Status(int(s))] for s in self.status.tolist()]


class _Evaluator:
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


def _resolve(line_search: str) -> str:
    if line_search not in LINE_SEARCHES:
        raise ConfigError(f"line_search must be one of {LINE_SEARCHES}, got {line_search!r}")
    return line_search


def _relative_grad(f: Tensor, g: Tensor) -> Tensor:
    """|g|_inf / max(1, |f|) per row: f (n,), g (n, D) -> (n,)."""
    return g.abs().amax(dim=-1) / f.abs().clamp_min(1.0)


# ---------------------------------------------------------------------------------------------
# line searches (minimisation form: phi(t) = F(x + t d), phi'(0) = gtd0 < 0)
# ---------------------------------------------------------------------------------------------


def _cubic_minimiser(
    t1: Tensor, f1: Tensor, g1: Tensor, t2: Tensor, f2: Tensor, g2: Tensor, lo: Tensor, hi: Tensor
) -> Tensor:
    """Minimiser of the cubic through (t1, f1, g1), (t2, f2, g2), clamped to [lo, hi].

    Nocedal & Wright (3.59); where the cubic has no minimiser, or the data are not finite,
    the midpoint of [lo, hi] is returned.
    """
    d1 = g1 + g2 - 3.0 * (f1 - f2) / (t1 - t2)
    disc = d1 * d1 - g1 * g2
    d2 = torch.sign(t2 - t1) * disc.clamp_min(0.0).sqrt()
    t = t2 - (t2 - t1) * (g2 + d2 - d1) / (g2 - g1 + 2.0 * d2)
    good = torch.isfinite(t) & (disc >= 0)
    return torch.where(good, torch.minimum(torch.maximum(t, lo), hi), 0.5 * (lo + hi))


@dataclass
class _LineSearchResult:
    t: Tensor  # (n,) accepted step, 0 where it failed
    f: Tensor  # (n,) F at the accepted point
    g: Tensor  # (n, D) grad F there
    ok: Tensor  # (n,) bool


def _trial(
    evaluate: Callable, x: Tensor, d: Tensor, t: Tensor, sub: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Objective, gradient and slope along ``d`` at step ``t`` for the rows ``sub`` still searching.

    Rows outside ``sub`` get f = inf, g = 0 and slope NaN; a non-finite value counts as inf
    (a failed trial) and its slope as NaN, so no acceptance test can pass on it.
    """
    f_s, g_s = evaluate(x[sub] + t[sub, None] * d[sub], sub)
    f_t = torch.full_like(t, math.inf)
    g_t = torch.zeros_like(x)
    f_t[sub] = torch.where(torch.isfinite(f_s), f_s, math.inf)
    g_t[sub] = g_s
    gtd_t = torch.where(torch.isfinite(f_t), (g_t * d).sum(-1), torch.nan)
    return f_t, g_t, gtd_t


def _strong_wolfe(
    evaluate, x: Tensor, f0: Tensor, g0: Tensor, d: Tensor, gtd0: Tensor, t0: Tensor, max_evals: int
) -> _LineSearchResult:
    """Per-row strong Wolfe search, bracketing then zoom (Nocedal & Wright Alg. 3.5/3.6).

    x, g0, d: (n, D); f0, gtd0, t0: (n,). ``evaluate(x_sub, sub)`` returns F, grad F on the
    rows ``sub`` of the n. Each row keeps its own bracket and stops on its own.
    """
    n = x.shape[0]
    dev = x.device
    bracketing = torch.ones(n, dtype=torch.bool, device=dev)
    searching = torch.ones(n, dtype=torch.bool, device=dev)
    first = torch.ones(n, dtype=torch.bool, device=dev)
    ok = torch.zeros(n, dtype=torch.bool, device=dev)
    t = t0.clone()
    # previous trial of the bracketing phase, then the zoom interval's ends (lo is always the
    # best point found so far that satisfies sufficient decrease)
    p_t, p_f, p_gtd, p_g = torch.zeros_like(t), f0.clone(), gtd0.clone(), g0.clone()
    lo_t, lo_f, lo_gtd, lo_g = p_t.clone(), f0.clone(), gtd0.clone(), g0.clone()
    hi_t, hi_f, hi_gtd = p_t.clone(), f0.clone(), gtd0.clone()
    out_t, out_f, out_g = torch.zeros_like(t), f0.clone(), g0.clone()
    scale = x.abs().amax(dim=-1).clamp_min(1.0)
    d_inf = d.abs().amax(dim=-1)
    curvature_bound = -_C2 * gtd0
    noise = _VALUE_NOISE * f0.abs().clamp_min(1.0)

    for _ in range(max_evals):
        sub = torch.nonzero(searching).flatten()
        if sub.numel() == 0:
            break
        f_t, g_t, gtd_t = _trial(evaluate, x, d, t, sub)
        armijo = _sufficient_decrease(f_t, gtd_t, f0, gtd0, t, noise)
        wolfe = gtd_t.abs() <= curvature_bound

        # bracketing phase
        b = searching & bracketing
        to_zoom_prev = b & (~armijo | (~first & (f_t > p_f + noise)))
        accept_b = b & ~to_zoom_prev & wolfe
        to_zoom_cur = b & ~to_zoom_prev & ~wolfe & (gtd_t >= 0)
        extend = b & ~to_zoom_prev & ~accept_b & ~to_zoom_cur
        # zoom phase (rows that entered it at this trial are handled below, not here)
        z = searching & ~bracketing
        to_hi = z & (~armijo | (f_t > lo_f + noise))
        accept_z = z & ~to_hi & wolfe
        new_lo = z & ~to_hi & ~accept_z
        flip = new_lo & (gtd_t * (hi_t - lo_t) >= 0)

        accept = accept_b | accept_z
        out_t = torch.where(accept, t, out_t)
        out_f = torch.where(accept, f_t, out_f)
        out_g = torch.where(accept[:, None], g_t, out_g)
        ok |= accept
        searching &= ~accept

        # zoom interval updates: (lo, hi) = (prev, cur), (cur, prev), or the zoom rules
        def put(mask, dst, src):
            return torch.where(mask if dst.dim() == 1 else mask[:, None], src, dst)

        hi_t = put(to_zoom_prev | to_hi, hi_t, t)
        hi_f = put(to_zoom_prev | to_hi, hi_f, f_t)
        hi_gtd = put(to_zoom_prev | to_hi, hi_gtd, gtd_t)
        hi_t = put(to_zoom_cur, hi_t, p_t)
        hi_f = put(to_zoom_cur, hi_f, p_f)
        hi_gtd = put(to_zoom_cur, hi_gtd, p_gtd)
        hi_t, hi_f, hi_gtd = put(flip, hi_t, lo_t), put(flip, hi_f, lo_f), put(flip, hi_gtd, lo_gtd)
        lo_from_prev = to_zoom_prev
        lo_from_cur = to_zoom_cur | new_lo
        lo_t = put(lo_from_prev, put(lo_from_cur, lo_t, t), p_t)
        lo_f = put(lo_from_prev, put(lo_from_cur, lo_f, f_t), p_f)
        lo_gtd = put(lo_from_prev, put(lo_from_cur, lo_gtd, gtd_t), p_gtd)
        lo_g = put(lo_from_prev, put(lo_from_cur, lo_g, g_t), p_g)
        bracketing &= ~(to_zoom_prev | to_zoom_cur)

        # next trial: extrapolate in the bracketing phase, interpolate inside the zoom interval
        t_ext = _cubic_minimiser(p_t, p_f, p_gtd, t, f_t, gtd_t, t + 0.01 * (t - p_t), 10.0 * t)
        p_t, p_f = put(extend, p_t, t), put(extend, p_f, f_t)
        p_gtd, p_g = put(extend, p_gtd, gtd_t), put(extend, p_g, g_t)
        first &= ~b
        a, c = torch.minimum(lo_t, hi_t), torch.maximum(lo_t, hi_t)
        width = c - a
        # keep 10 % away from the ends so that the interval shrinks geometrically
        t_zoom = _cubic_minimiser(
            lo_t, lo_f, lo_gtd, hi_t, hi_f, hi_gtd, a + 0.1 * width, c - 0.1 * width
        )
        zooming = searching & ~bracketing
        t = torch.where(extend, t_ext, torch.where(zooming, t_zoom, t))

        # an interval too narrow to matter in float64: keep its best end
        narrow = zooming & (width * d_inf <= 1e-15 * scale)
        _keep_lo(narrow, lo_t, lo_f, lo_g, out_t, out_f, out_g, ok)
        searching &= ~narrow

    # out of evaluations: keep the best sufficient-decrease point seen
    left = searching.clone()
    best_t = torch.where(bracketing, p_t, lo_t)
    best_f = torch.where(bracketing, p_f, lo_f)
    best_g = torch.where(bracketing[:, None], p_g, lo_g)
    _keep_lo(left, best_t, best_f, best_g, out_t, out_f, out_g, ok)
    return _LineSearchResult(out_t, out_f, out_g, ok)


def _sufficient_decrease(
    f_t: Tensor, gtd_t: Tensor, f0: Tensor, gtd0: Tensor, t: Tensor, noise: Tensor
) -> Tensor:
    """Armijo's test, or, where f(t) and f(0) agree to round-off, its derivative form.

    For a quadratic, phi(t) <= phi(0) + c1 t phi'(0) is exactly phi'(t) <= (1 - 2 c1)|phi'(0)|;
    the second form stays meaningful when the values no longer resolve the decrease.
    """
    armijo = f_t <= f0 + _C1 * t * gtd0
    approximate = (f_t <= f0 + noise) & (gtd_t <= -(1.0 - 2.0 * _C1) * gtd0)
    return armijo | approximate


def _keep_lo(
    mask: Tensor,
    t: Tensor,
    f: Tensor,
    g: Tensor,
    out_t: Tensor,
    out_f: Tensor,
    out_g: Tensor,
    ok: Tensor,
) -> None:
    """In place: rows in ``mask`` with a positive step t accept (t, f, g); the others fail."""
    take = mask & (t > 0)
    out_t.copy_(torch.where(take, t, out_t))
    out_f.copy_(torch.where(take, f, out_f))
    out_g.copy_(torch.where(take[:, None], g, out_g))
    ok |= take


def _armijo(
    evaluate, x: Tensor, f0: Tensor, g0: Tensor, d: Tensor, gtd0: Tensor, t0: Tensor, max_evals: int
) -> _LineSearchResult:
    """Per-row backtracking to sufficient decrease, with safeguarded quadratic interpolation."""
    n = x.shape[0]
    searching = torch.ones(n, dtype=torch.bool, device=x.device)
    ok = torch.zeros_like(searching)
    t = t0.clone()
    out_t, out_f, out_g = torch.zeros_like(t), f0.clone(), g0.clone()
    noise = _VALUE_NOISE * f0.abs().clamp_min(1.0)
    for _ in range(max_evals):
        sub = torch.nonzero(searching).flatten()
        if sub.numel() == 0:
            break
        f_t, g_t, gtd_t = _trial(evaluate, x, d, t, sub)
        accept = searching & _sufficient_decrease(f_t, gtd_t, f0, gtd0, t, noise)
        out_t = torch.where(accept, t, out_t)
        out_f = torch.where(accept, f_t, out_f)
        out_g = torch.where(accept[:, None], g_t, out_g)
        ok |= accept
        searching &= ~accept
        # minimiser of the quadratic through phi(0), phi'(0), phi(t), kept in [0.1 t, 0.5 t]
        quad = -gtd0 * t * t / (2.0 * (f_t - f0 - gtd0 * t))
        quad = torch.where(torch.isfinite(quad), quad, 0.5 * t)
        t = torch.where(searching, torch.minimum(torch.maximum(quad, 0.1 * t), 0.5 * t), t)
    return _LineSearchResult(out_t, out_f, out_g, ok)


# ---------------------------------------------------------------------------------------------
# L-BFGS
# ---------------------------------------------------------------------------------------------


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
) -> OptimResult:
    """Maximise each row of ``objective`` independently by L-BFGS.

    x0: (N, D) starts (cast to float64; the device is taken from it). ``history`` is the
    number of (s, y) pairs each row keeps. A row whose L-BFGS direction finds no acceptable
    step drops its history and retries along steepest ascent; if that fails too it stops with
    ``Status.LINE_SEARCH_FAILED``. See the module docstring for ``row_indexed``.
    """
    line_search = _resolve(line_search)
    if history < 1 or max_iter < 0:
        raise ConfigError(f"history must be >= 1 and max_iter >= 0, got {history}, {max_iter}")
    search = _strong_wolfe if line_search == "strong_wolfe" else _armijo
    x = x0.detach().to(torch.float64).clone()
    n, dim = x.shape
    dev = x.device
    ev = _Evaluator(objective, n, row_indexed, dev)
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
    _update_status(status, all_rows, f, g, grad_tol, iterations, max_iter)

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
            _update_status(status, moved, f[moved], g[moved], grad_tol, iterations, max_iter)
    return _result(x, -f, -g, iterations, ev.evaluations, status, value_history, grad_tol)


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


def _update_status(
    status: Tensor,
    rows: Tensor,
    f: Tensor,
    g: Tensor,
    grad_tol: float,
    iterations: Tensor,
    max_iter: int,
) -> None:
    """Set the status of ``rows`` from F (n,), grad F (n, D) at their current points."""
    finite = torch.isfinite(f) & torch.isfinite(g).all(dim=-1)
    done = _relative_grad(f, g) <= grad_tol
    code = torch.full_like(rows, int(Status.RUNNING))
    code = torch.where(iterations[rows] >= max_iter, int(Status.MAX_ITER), code)
    code = torch.where(done, int(Status.CONVERGED), code)
    code = torch.where(finite, code, int(Status.NON_FINITE))
    status[rows] = code


def _result(
    x: Tensor,
    f: Tensor,
    g: Tensor,
    iterations: Tensor,
    evaluations: Tensor,
    status: Tensor,
    value_history: Tensor,
    grad_tol: float,
) -> OptimResult:
    rel = _relative_grad(f, g)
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
    )
    n_bad = int((~result.converged).sum())
    if n_bad:
        log.info("%d of %d rows did not reach relative gradient %.1e", n_bad, len(x), grad_tol)
    return result


# ---------------------------------------------------------------------------------------------
# damped Newton
# ---------------------------------------------------------------------------------------------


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


def _damped_newton_direction(g: Tensor, h: Tensor) -> Tensor:
    """Solve (-H + lam I) p = g per row with the smallest lam of 0, 1e-10 s, 1e-9 s, ... that
    makes the matrix positive definite (s = max(1, max |diag H|)); g (n, D), h (n, D, D).
    """
    n, dim = g.shape
    eye = torch.eye(dim, dtype=g.dtype, device=g.device)
    scale = h.diagonal(dim1=1, dim2=2).abs().amax(-1).clamp_min(1.0)
    lam = torch.zeros(n, dtype=g.dtype, device=g.device)
    p = torch.zeros_like(g)
    todo = torch.ones(n, dtype=torch.bool, device=g.device)
    for k in range(25):
        a = -h[todo] + lam[todo, None, None] * eye
        chol, info = torch.linalg.cholesky_ex(a)
        good = info == 0
        idx = torch.nonzero(todo).flatten()
        if good.any():
            sol = torch.cholesky_solve(g[idx[good], :, None], chol[good])[..., 0]
            p[idx[good]] = sol
        todo[idx[good]] = False
        if not todo.any():
            break
        lam[todo] = scale[todo] * 10.0 ** (k - 10)
    # still indefinite after the largest damping: fall back to scaled steepest ascent
    p[todo] = g[todo] / scale[todo, None]
    return p


def newton_maximise(
    objective: Objective,
    x0: Tensor,
    hessian: Hessian | None = None,
    *,
    max_iter: int = 100,
    grad_tol: float = 1e-6,
    max_line_search: int = 30,
    row_indexed: bool = False,
) -> OptimResult:
    """Maximise each row by damped Newton steps with Armijo backtracking.

    Meant for concave (or locally concave) problems: where -H is not positive definite it is
    shifted by a multiple of the identity until it is. ``hessian`` defaults to
    :func:`autograd_hessian`. Same result type and stopping test as :func:`lbfgs_maximise`.
    """
    if max_iter < 0:
        raise ConfigError(f"max_iter must be >= 0, got {max_iter}")
    hessian = hessian or autograd_hessian(objective, row_indexed)
    x = x0.detach().to(torch.float64).clone()
    n, _ = x.shape
    dev = x.device
    ev = _Evaluator(objective, n, row_indexed, dev)
    all_rows = torch.arange(n, device=dev)
    f, g = ev(x, all_rows, x)
    f, g = -f, -g
    iterations = torch.zeros(n, dtype=torch.long, device=dev)
    status = torch.full((n,), int(Status.RUNNING), dtype=torch.long, device=dev)
    value_history = torch.full((n, max_iter + 1), math.nan, dtype=x.dtype, device=dev)
    value_history[:, 0] = -f
    _update_status(status, all_rows, f, g, grad_tol, iterations, max_iter)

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

        ls = _armijo(evaluate, xr, fr, gr, d, gtd, torch.ones_like(gtd), max_line_search)
        status[rows[~ls.ok]] = int(Status.LINE_SEARCH_FAILED)
        moved = rows[ls.ok]
        if moved.numel():
            x[moved] = xr[ls.ok] + ls.t[ls.ok, None] * d[ls.ok]
            f[moved] = ls.f[ls.ok]
            g[moved] = ls.g[ls.ok]
            iterations[moved] += 1
            value_history[moved, iterations[moved]] = -f[moved]
            _update_status(status, moved, f[moved], g[moved], grad_tol, iterations, max_iter)
    return _result(x, -f, -g, iterations, ev.evaluations, status, value_history, grad_tol)
