"""The reward's Hessian as a differentiable function of the actions, and its derivative along
a direction (a third derivative of the reward), for the likelihood at the planner's optimum
(docs/method/optimum.md).

Notation as in :mod:`unpred.reward.derivatives`: N scenarios, K steps, D = 2K flattened
actions (v_0, omega_0, v_1, ...), p selected features, m directions per scenario. For weights
theta (p,), R(u) = theta^T F(u) and H_R(u) = sum_j theta_j H_j(u) (N, D, D). Along a direction
v (D,),

    T[v] = d/d eps H_R(u + eps v) at eps = 0        (N, D, D), symmetric, linear in v,

i.e. T[v]_ab = sum_c v_c d3R / du_a du_b du_c.

How, by the chain rule through s_k = (x_{k+1}, y_{k+1}, psi_{k+1}, v_k, omega_k): H_R is
assembled from the states and each step's local derivatives l_k (5,), L_k (5, 5) of
r_k = theta^T phi_norm(s_k). Along v, the states move by ds = J v (forward mode through the
rollout) and the local derivatives by dl_k = L_k w_k and dL_k = N_k[w_k], w_k = ds_k/du v,
with N_k (5, 5, 5) the local third derivatives (:func:`local_reward_derivatives`, 35
forward-mode passes for its symmetric entries). T[v] is then forward mode through the
assembly with those tangents. The assembly of :mod:`unpred.reward.derivatives` writes its
result in place (``out=``), which forward mode cannot follow, so :func:`assemble` below is the
same chain rule (same formulas; see that module's docstring for the derivation) written out
of place. The assembly is linear in the local derivatives, so theta is applied to them
first and it runs for one combined reward (p = 1), once per direction (``vmap``). Tests hold
:func:`assemble` equal to ``feature_derivatives`` and T equal to forward mode through the
torch.func reference Hessian.
"""

from __future__ import annotations

import torch
from torch.func import grad, jvp, vmap

from unpred.data.scenarios import ScenarioBatch
from unpred.data.tracks import DT
from unpred.reward.derivatives import (
    LOCAL_BLOCK,
    context_rows,
    derivative_inputs,
    local_derivatives,
)
from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    FeatureConfig,
    FeatureNormaliser,
    StepContext,
    features_at,
)
from unpred.utils.errors import ConfigError


def _suffix(t: torch.Tensor, dim: int, strict: bool) -> torch.Tensor:
    """sum_{k >= i} (or k > i when strict) of t along ``dim``, same shape."""
    inclusive = torch.flip(torch.cumsum(torch.flip(t, (dim,)), dim), (dim,))
    return inclusive - t if strict else inclusive


def assemble(
    x0: torch.Tensor,
    states: torch.Tensor,
    local_g: torch.Tensor,
    local_h: torch.Tensor,
    dt: float = DT,
) -> tuple[torch.Tensor, torch.Tensor]:
    """G (n, p, 2K) and H (n, p, 2K, 2K) by the chain rule through the unicycle, out of place.

    Args:
        x0: (n, 3); states: (n, K, 3) x_1..x_K; local_g (n, K, p, 5) and local_h
            (n, K, p, 5, 5): derivatives of each step's features wrt
            s_k = (x_{k+1}, y_{k+1}, psi_{k+1}, v_k, omega_k)
            (:func:`unpred.reward.derivatives.local_derivatives`).
    """
    n, k, _ = states.shape
    p = local_g.shape[2]
    dtype, device = states.dtype, states.device
    # Only position differences enter: centring them keeps the cancelling products small.
    centre = states[..., :2].mean(dim=1, keepdim=True)
    pos = states[..., :2] - centre
    px, py = pos.unbind(-1)
    psi_now = torch.cat([x0[:, 2:3], states[:, :-1, 2]], dim=1)  # psi_0..psi_{K-1}
    cos_now, sin_now = torch.cos(psi_now), torch.sin(psi_now)

    zeros, ones = torch.zeros_like(px), torch.ones_like(px)
    # A_i (n, K, 6, 2): columns (v_i, omega_i); rows (x, y, psi, v, omega, q-coefficient).
    col_v = torch.stack([dt * cos_now, dt * sin_now, zeros, zeros, zeros, zeros], dim=-1)
    col_w = torch.stack([dt * py, -dt * px, dt * ones, zeros, zeros, ones], dim=-1)
    a_blk = torch.stack([col_v, col_w], dim=-1)
    own = torch.zeros(6, 2, dtype=dtype, device=device)
    own[3, 0] = own[4, 1] = 1.0
    b_blk = a_blk + own

    q = torch.stack([-dt * py, dt * px, zeros, zeros, zeros], dim=-1)  # (n, K, 5)
    eye5 = torch.eye(5, dtype=dtype, device=device).expand(n, k, 5, 5)
    big_q = torch.cat([eye5, q.unsqueeze(-1)], dim=-1)  # (n, K, 5, 6)
    lh = torch.einsum("nkac,nkpab,nkbd->nkpcd", big_q, local_h, big_q)  # (n, K, p, 6, 6)
    lg = torch.einsum("nkac,nkpa->nkpc", big_q, local_g)  # (n, K, p, 6)

    grad = torch.einsum("nkct,nkpc->nkpt", b_blk, lg) + torch.einsum(
        "nkct,nkpc->nkpt", a_blk, _suffix(lg, 1, strict=True)
    )
    grad = grad.permute(0, 2, 1, 3).reshape(n, p, 2 * k)

    right = torch.einsum("nkpcd,nkdu->nkpcu", lh, b_blk) + torch.einsum(
        "nkpcd,nkdu->nkpcu", _suffix(lh, 1, strict=True), a_blk
    )  # (n, K, p, 6, 2)

    gx, gy = local_g[..., 0], local_g[..., 1]  # (n, K, p)
    sum_gx, sum_gy = _suffix(gx, 1, strict=False), _suffix(gy, 1, strict=False)
    v_w = dt**2 * (cos_now[..., None] * sum_gy - sin_now[..., None] * sum_gx)
    moment = _suffix(gx * px[..., None] + gy * py[..., None], 1, strict=True)
    w_w = -(dt**2) * (moment - px[..., None] * (sum_gx - gx) - py[..., None] * (sum_gy - gy))
    a_ext = torch.cat([a_blk, torch.stack([zeros, ones], dim=-1).unsqueeze(2)], dim=2)
    r_ext = torch.cat([right, torch.stack([v_w, w_w], dim=-1).unsqueeze(3)], dim=3)
    a_rows = a_ext.permute(0, 1, 3, 2).reshape(n, 2 * k, 7)
    r_cols = r_ext.permute(0, 2, 3, 1, 4).reshape(n, p, 7, 2 * k)
    full = torch.einsum("nic,npcj->npij", a_rows, r_cols)
    mirror = torch.einsum("npci,njc->npij", r_cols, a_rows)
    ar = torch.arange(k, device=device)
    above = (ar[:, None] < ar[None, :]).repeat_interleave(2, 0).repeat_interleave(2, 1)
    same = (ar[:, None] == ar[None, :]).repeat_interleave(2, 0).repeat_interleave(2, 1)

    # Diagonal blocks: A_i^T R_i + (B_i - A_i)^T Lh_i B_i, plus the curvature's (omega_i,
    # omega_i) entry; spread onto the block diagonal and chosen by a mask (no in-place write).
    corner = torch.zeros(2, 2, dtype=dtype, device=device)
    corner[1, 1] = 1.0
    diag = (
        torch.einsum("nkct,nkpcu->npktu", a_blk, right)
        + torch.einsum("ct,nkpcd,nkdu->npktu", own, lh, b_blk)
        + w_w.transpose(1, 2)[..., None, None] * corner
    )
    eye_k = torch.eye(k, dtype=dtype, device=device)
    blocks = torch.einsum("npktu,kl->npktlu", diag, eye_k).reshape(n, p, 2 * k, 2 * k)
    hess = torch.where(same, blocks, torch.where(above, full, mirror))
    return grad, hess


SYMMETRIC_TRIPLES = tuple((a, b, c) for a in range(5) for b in range(a, 5) for c in range(b, 5))
"""The 35 index triples a <= b <= c of a symmetric third-derivative tensor in 5 variables."""


def local_reward_derivatives(
    states: torch.Tensor,
    actions: torch.Tensor,
    ctx: StepContext,
    config: FeatureConfig,
    index: list[int],
    weight: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """First, second and third derivatives of each step's reward r_k = weight^T phi_raw[index]
    wrt s_k = (x_{k+1}, y_{k+1}, psi_{k+1}, v_k, omega_k).

    Args:
        states: (n, K, 3) x_1..x_K; actions: (n, K, 2); ctx on (n, K); index: p feature
        indices; weight (p,): theta times the normaliser's scales.

    Returns:
        l (n, K, 5), L (n, K, 5, 5), N (n, K, 5, 5, 5), the last two symmetric.
    """
    n, k, _ = states.shape
    points = torch.cat([states, actions], dim=-1).reshape(n * k, 5)
    flat_ctx = StepContext(*(t.reshape(n * k, *t.shape[2:]) for t in ctx))

    def reward(s: torch.Tensor) -> torch.Tensor:  # (P, 5) -> (P,)
        return features_at(s[:, :3], s[:, 3:], flat_ctx, config)[:, index] @ weight

    # Points do not interact, so a forward-mode pass with the same unit tangent at every point
    # gives every point's derivative along that coordinate; the tensors are symmetric, so the
    # 35 triples a <= b <= c (and the pairs among them) are all that is computed.
    eye = torch.eye(5, dtype=points.dtype, device=points.device)
    unit = eye[:, None, :].expand(5, n * k, 5)
    first = vmap(lambda t: jvp(reward, (points,), (t,))[1])(unit)  # (5, P)
    a, b, c = (torch.tensor(i, device=points.device) for i in zip(*SYMMETRIC_TRIPLES, strict=True))

    def third(ta: torch.Tensor, tb: torch.Tensor, tc: torch.Tensor):
        def along_a(s):
            return jvp(reward, (s,), (ta,))[1]

        def along_ab(s):
            return jvp(along_a, (s,), (tb,))[1]

        return jvp(along_ab, (points,), (tc,))

    second_ab, third_abc = vmap(third)(unit[a], unit[b], unit[c])  # (35, P) each
    big_l = points.new_zeros(n * k, 5, 5)
    big_n = points.new_zeros(n * k, 5, 5, 5)
    for i, j in ((a, b), (b, a)):
        big_l[:, i, j] = second_ab.T
    for i, j, m in ((a, b, c), (a, c, b), (b, a, c), (b, c, a), (c, a, b), (c, b, a)):
        big_n[:, i, j, m] = third_abc.T
    return (
        first.T.reshape(n, k, 5),
        big_l.reshape(n, k, 5, 5),
        big_n.reshape(n, k, 5, 5, 5),
    )


def _reward_inputs(
    scene: ScenarioBatch,
    actions: torch.Tensor,
    theta: torch.Tensor,
    normaliser: FeatureNormaliser,
    features: tuple[str, ...],
) -> tuple[list[int], torch.Tensor, torch.Tensor, StepContext]:
    """:func:`~unpred.reward.derivatives.derivative_inputs` with the features' scales times
    theta (p,): the weights of R's local derivatives."""
    index, scale, x0, ctx = derivative_inputs(scene, actions, normaliser, features)
    assert theta.shape == (len(index),), f"theta {tuple(theta.shape)} for {len(index)} features"
    return index, scale * theta.to(scale), x0, ctx


def hessian_directional_derivatives(
    scene: ScenarioBatch,
    actions: torch.Tensor,
    directions: torch.Tensor,
    theta: torch.Tensor,
    config: FeatureConfig,
    normaliser: FeatureNormaliser,
    features: tuple[str, ...],
    *,
    chunk_size: int = 8,
    dt: float = DT,
) -> torch.Tensor:
    """T[v_i] = D_u H_R(u)[v_i] (N, m, 2K, 2K) for directions (N, m, 2K) at actions (N, K, 2).

    R = theta^T F with F the summed normalised ``features``; computed in the dtype and on the
    device of ``actions`` (float64 for the likelihood). By the chain rule: the tangent of
    s_k along v, w_k = ds_k/du v, gives the tangents of the local derivatives,
    dl_k = L_k w_k and dL_k = N_k[w_k]; forward mode through :func:`assemble` with those
    tangents and that of the states is T[v]. The local derivatives go in blocks of
    ``LOCAL_BLOCK`` scenarios, the assembly ``chunk_size`` at a time (about
    40 * chunk_size * m * (2K)^2 * 8 bytes of temporaries).
    """
    if chunk_size < 1:
        raise ConfigError(f"chunk_size must be >= 1, got {chunk_size}")
    n, k, _ = actions.shape
    m = directions.shape[1]
    assert directions.shape == (n, m, 2 * k), f"directions {tuple(directions.shape)}"
    index, weight, x0, ctx = _reward_inputs(scene, actions, theta, normaliser, features)
    actions = actions.detach()
    directions = directions.detach().to(actions).reshape(n, m, k, 2).transpose(0, 1)
    out = actions.new_empty(n, m, 2 * k, 2 * k)
    block = max(chunk_size, LOCAL_BLOCK)
    for start in range(0, n, block):
        rows = slice(start, start + block)
        x0_b, u_b, v_b = x0[rows], actions[rows], directions[:, rows]  # v_b (m, b, K, 2)
        states = rollout(x0_b, u_b, dt)
        local_g, local_h, local_n = local_reward_derivatives(
            states, u_b, context_rows(ctx, rows), config, index, weight
        )

        def roll(u: torch.Tensor, x0_b=x0_b) -> torch.Tensor:
            return rollout(x0_b, u, dt)

        d_states = vmap(lambda v, roll=roll, u_b=u_b: jvp(roll, (u_b,), (v,))[1])(v_b)
        w = torch.cat([d_states, v_b], dim=-1)  # (m, b, K, 5)
        d_g = torch.einsum("nkab,mnkb->mnka", local_h, w)
        d_h = torch.einsum("nkabc,mnkc->mnkab", local_n, w)
        for sub in range(0, states.shape[0], chunk_size):
            part = slice(sub, sub + chunk_size)
            x0_c = x0_b[part]

            def hess(st, lg, lh, x0_c=x0_c) -> torch.Tensor:
                return assemble(x0_c, st, lg.unsqueeze(2), lh.unsqueeze(2), dt)[1][:, 0]

            primal = (states[part], local_g[part], local_h[part])

            def along(ds, dg, dh, hess=hess, primal=primal) -> torch.Tensor:
                return jvp(hess, primal, (ds, dg, dh))[1]

            t = vmap(along)(d_states[:, part], d_g[:, part], d_h[:, part])  # (m, c, D, D)
            out[start + sub : start + sub + t.shape[1]] = t.transpose(0, 1)
    return out


def _contracted_third(
    states: torch.Tensor,
    actions: torch.Tensor,
    ctx: StepContext,
    config: FeatureConfig,
    index: list[int],
    weight: torch.Tensor,
    cotangent: torch.Tensor,
) -> torch.Tensor:
    """c_k = sum_ab C_k,ab N_k,abc (n, K, 5): the local third derivatives of each step's reward
    contracted with symmetric ``cotangent`` C (n, K, 5, 5), without forming N_k.

    c_k is the gradient wrt s_k of <C_k, L_k(s_k)> = sum_a D^2 r_k[e_a, C_k e_a]: five
    second-order forward passes (tangents e_a and the a-th column of C, which differ per point)
    under one reverse pass, instead of the 35 third-order passes of the full tensor.
    """
    n, k, _ = states.shape
    points = torch.cat([states, actions], dim=-1).reshape(n * k, 5).detach()
    flat_ctx = StepContext(*(t.reshape(n * k, *t.shape[2:]) for t in ctx))
    columns = cotangent.reshape(n * k, 5, 5).permute(2, 0, 1)  # (5, P, 5): C e_a per point
    eye = torch.eye(5, dtype=points.dtype, device=points.device)
    unit = eye[:, None, :].expand(5, n * k, 5)

    def reward(s: torch.Tensor) -> torch.Tensor:  # (P, 5) -> (P,)
        return features_at(s[:, :3], s[:, 3:], flat_ctx, config)[:, index] @ weight

    def second(s: torch.Tensor, ta: torch.Tensor, tb: torch.Tensor) -> torch.Tensor:
        def along_a(x):
            return jvp(reward, (x,), (ta,))[1]

        return jvp(along_a, (s,), (tb,))[1]  # (P,)

    def contraction(s: torch.Tensor) -> torch.Tensor:
        return vmap(second, in_dims=(None, 0, 0))(s, unit, columns).sum()

    return grad(contraction)(points).reshape(n, k, 5)


def hessian_contraction_gradient(
    scene: ScenarioBatch,
    actions: torch.Tensor,
    weights: torch.Tensor,
    theta: torch.Tensor,
    config: FeatureConfig,
    normaliser: FeatureNormaliser,
    features: tuple[str, ...],
    *,
    chunk_size: int = 8,
    dt: float = DT,
) -> torch.Tensor:
    """c = grad_u <W, H_R(u)> (N, 2K) at actions (N, K, 2), for fixed ``weights`` W (N, 2K, 2K).

    Then <W, T[v]> = c . v for every direction v: the likelihood at the optimum needs
    tr(M T[s_k]) for its p sensitivities s_k only contracted with one matrix M per scenario,
    and this is one reverse pass instead of p forward passes of
    :func:`hessian_directional_derivatives` (tests hold the two equal).

    By the chain rule: reverse mode through :func:`assemble` gives the cotangents of the states,
    the local gradients l_k and Hessians L_k; through dl_k = L_k w_k and dL_k = N_k[w_k]
    (w_k = ds_k/du v) they become one covector of s_k per step (:func:`_contracted_third` for the
    N_k part), and one reverse pass through the rollout takes that to u.
    """
    if chunk_size < 1:
        raise ConfigError(f"chunk_size must be >= 1, got {chunk_size}")
    n, k, _ = actions.shape
    assert weights.shape == (n, 2 * k, 2 * k), f"weights {tuple(weights.shape)}"
    index, weight, x0, ctx = _reward_inputs(scene, actions, theta, normaliser, features)
    actions = actions.detach()
    weights = weights.detach().to(actions)
    out = actions.new_empty(n, 2 * k)
    block = max(chunk_size, LOCAL_BLOCK)
    for start in range(0, n, block):
        rows = slice(start, start + block)
        x0_b, u_b = x0[rows], actions[rows]
        ctx_b = context_rows(ctx, rows)
        states = rollout(x0_b, u_b, dt)
        # The theta-weighted sums of the features' local derivatives: those of r_k itself.
        local_g, local_h = (
            t.sum(2) for t in local_derivatives(states, u_b, ctx_b, config, index, weight)
        )
        bar_states = torch.empty_like(states)
        bar_g = torch.empty_like(local_g)
        bar_h = torch.empty_like(local_h)
        for sub in range(0, states.shape[0], chunk_size):
            part = slice(sub, sub + chunk_size)
            primal = tuple(
                t[part].detach().requires_grad_(True) for t in (states, local_g, local_h)
            )
            with torch.enable_grad():
                h = assemble(x0_b[part], primal[0], primal[1].unsqueeze(2),
                             primal[2].unsqueeze(2), dt)[1][:, 0]  # fmt: skip
                value = (weights[rows][part] * h).sum()
                g_st, g_g, g_h = torch.autograd.grad(value, primal)
            bar_states[part], bar_g[part], bar_h[part] = g_st, g_g, g_h
        bar_h = 0.5 * (bar_h + bar_h.mT)  # L_k is symmetric: only its symmetric part counts
        covector = torch.einsum("nkab,nkb->nka", local_h, bar_g) + _contracted_third(
            states, u_b, ctx_b, config, index, weight, bar_h
        )  # (b, K, 5) along s_k = (x_{k+1}, y_{k+1}, psi_{k+1}, v_k, omega_k)
        u_leaf = u_b.detach().requires_grad_(True)
        with torch.enable_grad():
            rolled = rollout(x0_b, u_leaf, dt)
            value = (rolled * (bar_states + covector[..., :3])).sum()
            (through_states,) = torch.autograd.grad(value, (u_leaf,))
        out[rows] = (through_states + covector[..., 3:]).reshape(-1, 2 * k)
    return out
