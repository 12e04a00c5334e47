"""Per-row line searches for the batched optimisers, in minimisation form.

Each of the n rows searches phi(t) = F(x + t d) along its own descent direction d, with
phi'(0) = gtd0 < 0; the rows still searching are evaluated together and each stops on its own.
``evaluate(x_sub, sub)`` returns F (len(sub),) and grad F (len(sub), D) at the points x_sub of
the rows ``sub`` (positions among the n).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from unpred.utils.errors import ConfigError

LINE_SEARCHES = ("strong_wolfe", "armijo")

_C1 = 1e-4  # sufficient-increase constant of both line searches (Nocedal & Wright 3.1)
_C2 = 0.9  # curvature constant of the strong Wolfe search, the usual quasi-Newton value
# Objective values closer than this (relative to max(1, |f|)) are treated as equal, since the
# round-off of a sum of many terms is of this order; there the line search judges a step by
# its directional derivative instead (Hager & Zhang's approximate Wolfe conditions).
_VALUE_NOISE = 1e-11

Evaluate = Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]
"""``evaluate(x_sub (s, D), sub (s,)) -> (F (s,), grad F (s, D))`` on the rows ``sub``."""


def resolve_line_search(line_search: str) -> str:
    """``line_search`` after checking that it names one of ``LINE_SEARCHES``."""
    if line_search not in LINE_SEARCHES:
        raise ConfigError(f"line_search must be one of {LINE_SEARCHES}, got {line_search!r}")
    return line_search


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
class LineSearchResult:
    """Outcome of a per-row line search over n rows."""

    t: Tensor  # (n,) accepted step, 0 where it failed
    f: Tensor  # (n,) F at the accepted point
    g: Tensor  # (n, D) grad F there
    ok: Tensor  # (n,) bool


def _trial(
    evaluate: Evaluate, x: Tensor, d: Tensor, t: Tensor, sub: Tensor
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


def strong_wolfe(
    evaluate: Evaluate,
    x: Tensor,
    f0: Tensor,
    g0: Tensor,
    d: Tensor,
    gtd0: Tensor,
    t0: Tensor,
    max_evals: int,
) -> LineSearchResult:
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
    return LineSearchResult(out_t, out_f, out_g, ok)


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


def armijo(
    evaluate: Evaluate,
    x: Tensor,
    f0: Tensor,
    g0: Tensor,
    d: Tensor,
    gtd0: Tensor,
    t0: Tensor,
    max_evals: int,
) -> LineSearchResult:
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
    return LineSearchResult(out_t, out_f, out_g, ok)
