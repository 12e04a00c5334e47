"""Which demonstrations can enter an IRL fit, and whether they are exactly optimal
(docs/method/irl.md).

Shapes as in :mod:`unpred.irl.likelihood`: G (N, p, D), Hs (N, p, D, D), theta (p,).

- Bad inputs: shapes that do not match, non-floating dtypes, asymmetric Hessians.
- Demonstrations with non-finite values, and those for which no theta >= 0 makes -H positive
  definite: their likelihood is never defined, so no regulariser could ever be driven to 0
  with them in. They are excluded and listed.
- Exactly optimal demonstrations (g = 0 for all of them along some theta >= 0) make the
  likelihood grow without bound in that direction: :func:`null_direction` finds it before the
  fit, so that :func:`unpred.irl.fit_irl` reports that case instead of returning a huge theta.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize
import torch
from torch import Tensor

from unpred.irl.likelihood import cholesky_factor, combine, default_chunk
from unpred.utils.errors import ConfigError, DataError


def check_shapes(G: Tensor, Hs: Tensor, feature_names: Sequence[str]) -> None:
    """Raise DataError (ConfigError for the names) unless G is (N, p, D), Hs (N, p, D, D),
    both floating point, with p feature names."""
    if G.ndim != 3 or Hs.ndim != 4:
        raise DataError(
            f"G must be (N, p, D) and Hs (N, p, D, D); got {tuple(G.shape)}, {tuple(Hs.shape)}"
        )
    n, p, d = G.shape
    if Hs.shape != (n, p, d, d):
        raise DataError(
            f"Hs must be {(n, p, d, d)} to match G {tuple(G.shape)}, got {tuple(Hs.shape)}"
        )
    if len(feature_names) != p:
        raise ConfigError(f"{len(feature_names)} feature names for {p} features")
    if not (G.is_floating_point() and Hs.is_floating_point()):
        raise DataError(f"G and Hs must be floating point, got {G.dtype} and {Hs.dtype}")


@dataclass
class HessianSummary:
    """What screening needs of Hs, from one pass over it.

    finite: (N,) True where G[n] and Hs[n] are finite; asymmetry: (N, p) max |H_j - H_j^T|;
    size: (N, p) max |H_j| (both 0 where not finite).
    """

    finite: Tensor
    asymmetry: Tensor
    size: Tensor

    def feature_size(self, rows: Tensor | None = None) -> Tensor:
        """(p,) max |H_j| over the finite demonstrations (of ``rows`` (M,) when given)."""
        size = self.size if rows is None else self.size[rows]
        if not size.shape[0]:
            return torch.zeros(size.shape[1:], dtype=size.dtype, device=size.device)
        return size.amax(0)


def summarise_hessians(G: Tensor, Hs: Tensor) -> HessianSummary:
    """:class:`HessianSummary` of G (N, p, D), Hs (N, p, D, D): one pass over Hs, a few
    demonstrations at a time so that the temporaries stay in cache (Hs is the largest array
    of a fit, and every pass over it costs about as much as a factorisation)."""
    n, p = Hs.shape[:2]
    chunk = default_chunk(Hs.device, 8)
    asym = torch.empty(n, p, dtype=Hs.dtype, device=Hs.device)
    size = torch.empty_like(asym)
    for start in range(0, n, chunk):
        Hc = Hs[start : start + chunk]
        # amax propagates NaN and inf, so the sizes also tell which Hessians are finite.
        size[start : start + chunk] = Hc.abs().amax(dim=(-2, -1))
        asym[start : start + chunk] = (Hc - Hc.mT).abs().amax(dim=(-2, -1))
    finite = torch.isfinite(G).all(dim=(1, 2)) & torch.isfinite(size).all(dim=1)
    asym = torch.where(finite[:, None], asym, torch.zeros_like(asym))
    size = torch.where(finite[:, None], size, torch.zeros_like(size))
    return HessianSummary(finite, asym, size)


def check_symmetric(summary: HessianSummary, rows: Tensor, feature_names: Sequence[str]) -> None:
    """Raise DataError naming the first demonstration and feature whose Hessian is not symmetric.

    Only the demonstrations where ``rows`` (N,) is True are checked. Cholesky reads one
    triangle and the gradient contracts the whole matrix, so an asymmetric input would make
    value and gradient disagree; 1e-6 relative is far above rounding.
    """
    asym, size = summary.asymmetry, summary.size
    bad = rows[:, None] & (asym > 1e-6 * size)
    if bool(bad.any()):
        # the first demonstration, then its first feature, as a row-by-row reading finds them
        row, j = (int(v) for v in torch.nonzero(bad)[0])
        raise DataError(
            f"Hessian not symmetric (max |H - H^T| = {float(asym[row, j]):.3g}, |H| = "
            f"{float(size[row, j]):.3g})",
            row=row + 1,
            column=feature_names[j],
        )


def _max_min_eigenvalue(B: Tensor) -> float:
    """max over the simplex of lambda_min(sum_j w_j B_j) for B (p, D, D), features normalised.

    lambda_min of a linear matrix function is concave in w, so a local search suffices; it
    starts at the best of the uniform weights and the vertices. Positive means some theta >= 0
    makes this demonstration's -H positive definite.
    """
    p = B.shape[0]
    norms = torch.linalg.matrix_norm(B).clamp_min(1e-300)
    Bn = (B / norms[:, None, None]).cpu().numpy()

    def neg_lmin(w: np.ndarray) -> tuple[float, np.ndarray]:
        vals, vecs = np.linalg.eigh(np.tensordot(w, Bn, axes=1))
        v = vecs[:, 0]
        return -vals[0], -np.einsum("i,jik,k->j", v, Bn, v)

    starts = [np.full(p, 1.0 / p)] + [np.eye(p)[j] for j in range(p)]
    best = min(starts, key=lambda w: neg_lmin(w)[0])
    if -neg_lmin(best)[0] > 0:
        return -neg_lmin(best)[0]
    res = scipy.optimize.minimize(
        neg_lmin,
        best,
        jac=True,
        method="SLSQP",
        bounds=[(0.0, 1.0)] * p,
        constraints=[{"type": "eq", "fun": lambda w: w.sum() - 1.0, "jac": lambda w: np.ones(p)}],
    )
    return -float(res.fun)


def _candidate_directions(size: Tensor) -> Tensor:
    """Weights to try first when looking for a negative-definite H: (c, p).

    ``size``: (p,) max |H_j| over the demonstrations concerned. In units where every
    feature's Hessian has the same size: all features together, each alone and each pair
    (phi_v and phi_a together, say, are negative definite where neither is alone).
    """
    p = size.shape[0]
    size = size.clamp_min(1e-300)
    eye = torch.eye(p, dtype=size.dtype, device=size.device)
    pairs = [eye[i] + eye[j] for i in range(p) for j in range(i + 1, p)]
    return torch.stack([torch.ones(p, dtype=size.dtype, device=size.device), *eye, *pairs]) / size


def _some_candidate_works(G: Tensor, Hs: Tensor, idx: Tensor, candidates: Tensor) -> Tensor:
    """(M,) True where some row w of ``candidates`` (c, p) makes -H of demonstration idx (M,)
    positive definite. A few demonstrations at a time, each factorised only until one
    candidate works, so that Hs is read once and never copied whole."""
    chunk = default_chunk(Hs.device, 8)
    works = torch.zeros(len(idx), dtype=torch.bool, device=idx.device)
    for start in range(0, len(idx), chunk):
        rows = torch.arange(start, min(start + chunk, len(idx)), device=idx.device)
        Gc, Hc = G[idx[rows]], Hs[idx[rows]]
        for w in candidates:
            _, A = combine(w, Gc, Hc)
            ok = cholesky_factor(A)[1]
            works[rows[ok]] = True
            rows, Gc, Hc = rows[~ok], Gc[~ok], Hc[~ok]
            if not len(rows):
                break
    return works


def screen_demonstrations(
    G: Tensor,
    Hs: Tensor,
    theta_start: Tensor,
    tol: float = 1e-10,
    *,
    summary: HessianSummary | None = None,
    ok_at_start: Tensor | None = None,
) -> tuple[Tensor, list[dict[str, Any]]]:
    """Which demonstrations can enter the fit.

    Excluded, with the reason: non-finite values in G or Hs, and demonstrations for which no
    theta >= 0 makes -H positive definite (their likelihood is never defined, so no
    regulariser could ever be driven to 0 with them in). Only the ones not negative definite
    at ``theta_start`` are examined: first with batched Cholesky factors at a few candidate
    weightings, then, for those still failing, by maximising the smallest eigenvalue.

    ``summary``: :func:`summarise_hessians` of G, Hs when the caller has it; ``ok_at_start``:
    (N,) where -H at ``theta_start`` is known positive definite (from a factorisation the
    caller needs anyway; only its finite rows are trusted).

    Returns (keep (N,) bool, excluded [{"index", "reason"}]).
    """
    summary = summary or summarise_hessians(G, Hs)
    finite = summary.finite
    excluded = [
        {"index": int(i), "reason": "non-finite gradient or Hessian"}
        for i in torch.nonzero(~finite).flatten()
    ]
    keep = finite.clone()
    if ok_at_start is None:
        idx = torch.nonzero(finite).flatten()
        if len(idx):
            # Indexing copies Hs (N p D^2 values): only when some demonstration is left out.
            whole = len(idx) == G.shape[0]
            _, A = combine(theta_start, G if whole else G[idx], Hs if whole else Hs[idx])
            idx = idx[~cholesky_factor(A)[1]]
    else:
        idx = torch.nonzero(finite & ~ok_at_start).flatten()
    if len(idx):
        candidates = _candidate_directions(summary.feature_size(idx))
        idx = idx[~_some_candidate_works(G, Hs, idx, candidates)]
    for i in idx.tolist():
        if _max_min_eigenvalue(-Hs[i]) <= tol:
            keep[i] = False
            excluded.append({"index": i, "reason": "never negative definite for theta >= 0"})
    excluded.sort(key=lambda e: e["index"])
    return keep, excluded


def null_direction(
    G: Tensor, Hs: Tensor, tol: float = 1e-12, hess_size: Tensor | None = None
) -> np.ndarray | None:
    """A direction theta >= 0 with G_n theta = 0 for every demonstration, if there is one.

    Searches the simplex for the minimum of theta^T M theta with M = sum_n G_n G_n^T (p, p),
    after scaling M to unit diagonal so that features of any size compare. A feature whose
    gradient is zero at every demonstration is such a direction by itself. A direction counts
    only if its Hessian is non-zero somewhere: otherwise the likelihood is flat along it, not
    unbounded. ``hess_size``: (p,) max |H_j| over the demonstrations when the caller has it
    (:class:`HessianSummary`). Returns the direction (p,) with unit norm, or None.
    """
    M = torch.einsum("npd,nqd->pq", G, G).cpu().numpy()
    p = M.shape[0]
    if hess_size is None:
        hess_size = Hs.abs().amax(dim=(0, 2, 3))
    hess_size = hess_size.cpu().numpy()
    scale = np.sqrt(np.clip(np.diag(M), 0.0, None))
    candidates = []
    zero = scale <= tol * max(float(scale.max()), 1e-300)
    candidates += [np.eye(p)[j] for j in np.flatnonzero(zero)]
    live = np.flatnonzero(~zero)
    if len(live) >= 2:
        Mn = M[np.ix_(live, live)] / np.outer(scale[live], scale[live])
        q = len(live)
        res = scipy.optimize.minimize(
            lambda w: (w @ Mn @ w, 2.0 * Mn @ w),
            np.full(q, 1.0 / q),
            jac=True,
            method="SLSQP",
            bounds=[(0.0, 1.0)] * q,
            constraints=[{"type": "eq", "fun": lambda w: w.sum() - 1.0}],
            options={"ftol": 1e-16, "maxiter": 500},
        )
        if res.fun <= tol:
            w = np.zeros(p)
            w[live] = np.clip(res.x, 0.0, None) / scale[live]
            candidates.append(w)
    for w in candidates:
        if float(np.abs(w) @ hess_size) > 0:
            return w / np.linalg.norm(w)
    return None
