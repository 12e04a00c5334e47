"""Per-feature gradients and Hessians of the summed reward features wrt the actions
(docs/method/irl.md).

Notation: N scenarios, K steps, p selected features, actions u (N, K, 2) flattened row-major
to u = (v_0, omega_0, v_1, omega_1, ..., v_{K-1}, omega_{K-1}) (2K,), so v_i is entry 2i and
omega_i entry 2i + 1. For each feature j, F_j(u) = sum_k phi_norm_j(x_{k+1}(u), u_k) with the
states rolled out from x_0 by the unicycle; the results are

    G (N, p, 2K) = dF_j/du,        H (N, p, 2K, 2K) = d2F_j/du2,

through the rollout, so the curvature of the dynamics is included. R = theta^T F gives
g = G^T theta and H_R = sum_j theta_j H_j for the Laplace-approximation IRL.

Two implementations:
- ``reference_derivatives``: torch.func vmap(hessian(F)) through the rollout; simple, slow.
- ``assembled_derivatives`` (the default of ``feature_derivatives``): torch.func only for
  the local derivatives l_k (p, 5), L_k (p, 5, 5) of each step's features wrt
  s_k = (x_{k+1}, y_{k+1}, psi_{k+1}, v_k, omega_k); then the exact chain rule
  H = sum_k J_k^T L_k J_k + sum_k (l_k,x d2x_{k+1} + l_k,y d2y_{k+1}), J_k = ds_k/du,
  assembled in O(K^2) per feature from the structure of the unicycle:

  * psi_i = psi_0 + dt sum_{l<i} omega_l; x_{k+1} = x_0 + dt sum_{i<=k} v_i cos psi_i, so
    dp_{k+1}/dv_i = dt (cos, sin) psi_i and dp_{k+1}/domega_l = dt rot90(p_{k+1} - p_{l+1})
    for i, l <= k. Every column block of J_k with i < k is therefore Q_k A_i, with
    Q_k = [I_5 | q_k] (5, 6), q_k = dt (-y_{k+1}, x_{k+1}, 0, 0, 0), and A_i (6, 2) depending
    on i only; at i = k it is Q_k B_k with B_k = A_k + (the identity on the action rows).
    With Lh_k = Q_k^T L_k Q_k and suffix sums S_i = sum_{k>i} Lh_k, block (i, i') of
    sum_k J_k^T L_k J_k for i < i' is A_i^T (Lh_i' B_i' + S_i' A_i').
  * d2p_{k+1}/dv_i domega_l = dt^2 rot90(cos, sin) psi_i for l < i <= k, and
    d2p_{k+1}/domega_l domega_m = -dt^2 (p_{k+1} - p_{n+1}), n = max(l, m) < k, so the
    dynamics' curvature reduces to suffix sums over k of l_k,x and l_k,y (and of their
    products with the positions).
"""

from __future__ import annotations

import torch
from torch.func import hessian, jacrev, jvp, vmap

from unpred.data.scenarios import ScenarioBatch
from unpred.data.tracks import DT
from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    FeatureConfig,
    FeatureNormaliser,
    StepContext,
    feature_indices,
    features_at,
    step_context,
)
from unpred.utils.errors import ConfigError

METHODS = ("assembly", "reference")
LOCAL_BLOCK = 256
"""Scenarios per call of the local derivatives in the assembly (about 100 MB of temporaries)."""


def feature_derivatives(
    scene: ScenarioBatch,
    actions: torch.Tensor,
    config: FeatureConfig,
    normaliser: FeatureNormaliser,
    features: tuple[str, ...],
    *,
    method: str = "assembly",
    chunk_size: int = 16,
    dt: float = DT,
) -> tuple[torch.Tensor, torch.Tensor]:
    """G (N, p, 2K) and H (N, p, 2K, 2K) of the summed normalised ``features`` at ``actions``.

    Args:
        scene: N scenarios (x_0 = scene.ego_states[:, 0], neighbours at steps 1..K).
        actions: (N, K, 2) actions at which to differentiate (e.g. scene.ego_actions).
        config, normaliser: the features' hyperparameters and min-max normalisation.
        features: the p selected feature names, in the order of theta.
        method: "assembly" (exact chain rule, fast) or "reference" (torch.func end to end).
        chunk_size: scenarios per chunk; the assembly needs about
            3 * chunk_size * p * (2K)^2 * 8 bytes beside the output, the reference keeps 2K
            tangents of every intermediate.
        dt: time step of the rollout.

    The flattening of u is row-major over (K, 2): entry 2i is v_i, entry 2i + 1 is omega_i.
    Computed in the dtype and on the device of ``actions``.
    """
    if method not in METHODS:
        raise ConfigError(f"derivative method must be one of {METHODS}, got {method!r}")
    if chunk_size < 1:
        raise ConfigError(f"chunk_size must be >= 1, got {chunk_size}")
    impl = assembled_derivatives if method == "assembly" else reference_derivatives
    return impl(scene, actions, config, normaliser, features, chunk_size=chunk_size, dt=dt)


def weighted_hessian(theta: torch.Tensor, Hs: torch.Tensor) -> torch.Tensor:
    """sum_j theta_j H_j (N, D, D) from the features' Hessians Hs (N, p, D, D), theta (p,).

    One (p,) x (p, D*D) vector-matrix product per scenario, reading Hs in order (the
    transposed product is several times slower on CPU).
    """
    n, p, d, _ = Hs.shape
    return (theta.to(Hs) @ Hs.reshape(n, p, d * d)).reshape(n, d, d)


def derivative_inputs(
    scene: ScenarioBatch,
    actions: torch.Tensor,
    normaliser: FeatureNormaliser,
    features: tuple[str, ...],
) -> tuple[list[int], torch.Tensor, torch.Tensor, StepContext]:
    """Feature indices, their scales (p,), x_0 (N, 3) and the step context on (N, K), in the
    dtype and on the device of ``actions`` (N, K, 2)."""
    n, k = scene.num_scenarios, scene.horizon
    assert actions.shape == (n, k, 2), f"actions {tuple(actions.shape)} != {(n, k, 2)}"
    idx = feature_indices(features)
    actions = actions.detach()
    scale = normaliser.scale.to(actions)[idx]
    x0 = scene.ego_states[:, 0].to(actions)
    ctx = step_context(scene.to(actions.device), actions.dtype)
    return idx, scale, x0, ctx


def context_rows(ctx: StepContext, rows: slice) -> StepContext:
    """The step context of scenarios ``rows``."""
    return StepContext(*(t[rows] for t in ctx))


def reference_derivatives(
    scene: ScenarioBatch,
    actions: torch.Tensor,
    config: FeatureConfig,
    normaliser: FeatureNormaliser,
    features: tuple[str, ...],
    *,
    chunk_size: int = 16,
    dt: float = DT,
) -> tuple[torch.Tensor, torch.Tensor]:
    """G, H as in ``feature_derivatives`` by vmap(jacrev), vmap(hessian) through the rollout."""
    idx, scale, x0, ctx = derivative_inputs(scene, actions, normaliser, features)
    n, k, _ = actions.shape

    def summed(u: torch.Tensor, x0_i: torch.Tensor, ctx_i: StepContext) -> torch.Tensor:
        steps = u.reshape(k, 2)
        raw = features_at(rollout(x0_i, steps, dt), steps, ctx_i, config)  # (K, 7)
        return raw[:, idx].sum(0) * scale  # (p,)

    grad_fn, hess_fn = vmap(jacrev(summed)), vmap(hessian(summed))
    u = actions.detach().reshape(n, 2 * k)
    gs, hs = [], []
    for start in range(0, n, chunk_size):
        rows = slice(start, start + chunk_size)
        part = (u[rows], x0[rows], context_rows(ctx, rows))
        gs.append(grad_fn(*part))
        hs.append(hess_fn(*part))
    return torch.cat(gs), torch.cat(hs)


def assembled_derivatives(
    scene: ScenarioBatch,
    actions: torch.Tensor,
    config: FeatureConfig,
    normaliser: FeatureNormaliser,
    features: tuple[str, ...],
    *,
    chunk_size: int = 16,
    dt: float = DT,
) -> tuple[torch.Tensor, torch.Tensor]:
    """G, H as in ``feature_derivatives`` by the exact O(K^2) chain-rule assembly."""
    idx, scale, x0, ctx = derivative_inputs(scene, actions, normaliser, features)
    actions = actions.detach()
    n, k, _ = actions.shape
    p = len(idx)
    grad = actions.new_empty(n, p, 2 * k)
    hess = actions.new_empty(n, p, 2 * k, 2 * k)
    # The local derivatives are small (25 p numbers a step) and cost mostly per call, so they
    # go in large blocks; the assembly writes H and is fastest in cache-sized chunks.
    block = max(chunk_size, LOCAL_BLOCK)
    for start in range(0, n, block):
        rows = slice(start, start + block)
        states = rollout(x0[rows], actions[rows], dt)
        local_g, local_h = local_derivatives(
            states, actions[rows], context_rows(ctx, rows), config, idx, scale
        )
        for sub in range(0, states.shape[0], chunk_size):
            part = slice(sub, sub + chunk_size)
            out = slice(start + sub, start + sub + chunk_size)
            grad[out] = _assemble(
                x0[out], states[part], local_g[part], local_h[part], dt, out=hess[out]
            )
    return grad, hess


def local_derivatives(
    states: torch.Tensor,
    actions: torch.Tensor,
    ctx: StepContext,
    config: FeatureConfig,
    idx: list[int],
    scale: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Derivatives of each step's scaled features wrt s_k = (x_{k+1}, y_{k+1}, psi_{k+1}, v_k,
    omega_k).

    Args:
        states: (n, K, 3) x_1..x_K; actions: (n, K, 2); ctx on (n, K); idx: p feature indices;
        scale: (p,) normaliser scales.

    Returns:
        l (n, K, p, 5) and L (n, K, p, 5, 5).
    """
    n, k, _ = states.shape
    points = torch.cat([states, actions], dim=-1).reshape(n * k, 5)
    flat_ctx = StepContext(*(t.reshape(n * k, *t.shape[2:]) for t in ctx))

    def scaled(s: torch.Tensor) -> torch.Tensor:  # (P, 5) -> (P, p)
        return features_at(s[:, :3], s[:, 3:], flat_ctx, config)[:, idx] * scale

    # Points do not interact, so one forward-mode pass with the tangent e_c at every point
    # gives every point's derivative along s_c: 5 (then 5 x 5) batched passes in all.
    basis = torch.eye(5, dtype=points.dtype, device=points.device)
    basis = basis[:, None, :].expand(5, n * k, 5)

    def along(s: torch.Tensor) -> torch.Tensor:  # (5, P, p)
        return vmap(lambda t: jvp(scaled, (s,), (t,))[1])(basis)

    first, second = vmap(lambda t: jvp(along, (points,), (t,)))(basis)  # (5, 5, P, p)
    p = len(idx)
    local_g = first[0].permute(1, 2, 0).reshape(n, k, p, 5)
    local_h = second.permute(2, 3, 1, 0).reshape(n, k, p, 5, 5)
    return local_g, local_h


def _suffix(t: torch.Tensor, dim: int, strict: bool) -> torch.Tensor:
    """sum_{k >= i} (or k > i when strict) of t along ``dim``, same shape."""
    inclusive = torch.flip(torch.cumsum(torch.flip(t, (dim,)), dim), (dim,))
    if not strict:
        return inclusive
    return inclusive - t


def _assemble(
    x0: torch.Tensor,
    states: torch.Tensor,
    local_g: torch.Tensor,
    local_h: torch.Tensor,
    dt: float,
    out: torch.Tensor,
) -> torch.Tensor:
    """Chain rule through the unicycle (see the module docstring).

    Args:
        x0: (n, 3); states: (n, K, 3) x_1..x_K; local_g (n, K, p, 5); local_h (n, K, p, 5, 5).
        out: (n, p, 2K, 2K) contiguous, receives H (written in place: H is the bulk of the
            memory traffic, so it is written once).

    Returns:
        G (n, p, 2K).
    """
    n, k, _ = states.shape
    p = local_g.shape[2]
    # Only position differences enter the assembly: centring them keeps the products that
    # cancel below small, which preserves digits on long trajectories.
    centre = states[..., :2].mean(dim=1, keepdim=True)
    pos = states[..., :2] - centre  # (n, K, 2): p_1..p_K
    px, py = pos.unbind(-1)
    psi_now = torch.cat([x0[:, 2:3], states[:, :-1, 2]], dim=1)  # psi_0..psi_{K-1}
    cos_now, sin_now = torch.cos(psi_now), torch.sin(psi_now)

    zeros, ones = torch.zeros_like(px), torch.ones_like(px)
    # A_i (n, K, 6, 2): columns (v_i, omega_i); rows (x, y, psi, v, omega, q-coefficient).
    col_v = torch.stack([dt * cos_now, dt * sin_now, zeros, zeros, zeros, zeros], dim=-1)
    col_w = torch.stack([dt * py, -dt * px, dt * ones, zeros, zeros, ones], dim=-1)
    a_blk = torch.stack([col_v, col_w], dim=-1)
    own = torch.zeros(6, 2, dtype=states.dtype, device=states.device)
    own[3, 0] = own[4, 1] = 1.0
    b_blk = a_blk + own

    q = torch.stack([-dt * py, dt * px, zeros, zeros, zeros], dim=-1)  # (n, K, 5)
    eye5 = torch.eye(5, dtype=states.dtype, device=states.device).expand(n, k, 5, 5)
    big_q = torch.cat([eye5, q.unsqueeze(-1)], dim=-1)  # (n, K, 5, 6)
    lh = torch.einsum("nkac,nkpab,nkbd->nkpcd", big_q, local_h, big_q)  # (n, K, p, 6, 6)
    lg = torch.einsum("nkac,nkpa->nkpc", big_q, local_g)  # (n, K, p, 6)

    grad = torch.einsum("nkct,nkpc->nkpt", b_blk, lg) + torch.einsum(
        "nkct,nkpc->nkpt", a_blk, _suffix(lg, 1, strict=True)
    )
    grad = grad.permute(0, 2, 1, 3).reshape(n, p, 2 * k)

    # Gauss-Newton-like part sum_k J_k^T L_k J_k: block (i, j) for i < j is A_i^T R_j.
    right = torch.einsum("nkpcd,nkdu->nkpcu", lh, b_blk) + torch.einsum(
        "nkpcd,nkdu->nkpcu", _suffix(lh, 1, strict=True), a_blk
    )  # (n, K, p, 6, 2)

    # Curvature of the dynamics, weighted by the local position gradients (a_k, b_k).
    gx = local_g[..., 0]  # (n, K, p)
    gy = local_g[..., 1]
    sum_gx, sum_gy = _suffix(gx, 1, strict=False), _suffix(gy, 1, strict=False)
    v_w = dt**2 * (cos_now[..., None] * sum_gy - sin_now[..., None] * sum_gx)
    moment = _suffix(gx * px[..., None] + gy * py[..., None], 1, strict=True)
    w_w = -(dt**2) * (moment - px[..., None] * (sum_gx - gx) - py[..., None] * (sum_gy - gy))
    # v_w[i]: entry (v_i, omega_l) for every l < i; w_w[m]: (omega_l, omega_m) for l <= m.
    # Above the block diagonal both depend on the column only, so they ride along in the
    # product as a 7th channel that is 1 on omega rows: one matmul gives every block i < j.
    a_ext = torch.cat([a_blk, torch.stack([zeros, ones], dim=-1).unsqueeze(2)], dim=2)
    r_ext = torch.cat([right, torch.stack([v_w, w_w], dim=-1).unsqueeze(3)], dim=3)
    a_rows = a_ext.permute(0, 1, 3, 2).reshape(n, 2 * k, 7)
    r_cols = r_ext.permute(0, 2, 3, 1, 4).reshape(n, p, 7, 2 * k)
    # (n, p, 2K, 2K), right only above the block diagonal; the mirrored product is cheaper than
    # reading the transpose of the first.
    full = torch.einsum("nic,npcj->npij", a_rows, r_cols)
    mirror = torch.einsum("npci,njc->npij", r_cols, a_rows)
    ar = torch.arange(k, device=states.device)
    above = (ar[:, None] < ar[None, :]).repeat_interleave(2, 0).repeat_interleave(2, 1)
    hess = torch.where(above, full, mirror, out=out)

    # Diagonal blocks: B_i^T Lh_i B_i + A_i^T S_i A_i = A_i^T R_i + (B_i - A_i)^T Lh_i B_i,
    # plus the curvature's (omega_i, omega_i) entry.
    diag = torch.einsum("nkct,nkpcu->npktu", a_blk, right) + torch.einsum(
        "ct,nkpcd,nkdu->npktu", own, lh, b_blk
    )
    diag[..., 1, 1] += w_w.transpose(1, 2)
    hess.view(n, p, k, 2, k, 2).diagonal(dim1=2, dim2=4).copy_(diag.permute(0, 1, 3, 4, 2))
    return grad
