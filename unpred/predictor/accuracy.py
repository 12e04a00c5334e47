"""Predictor losses and metrics: bivariate-normal NLL, RMSE per horizon, constant velocity.

Notation: B samples, C manoeuvre classes, F future points at ``rate_hz`` (25 at 5 Hz), a
prediction ``(..., 5)`` = (mu_x, mu_y, sigma_x, sigma_y, rho) in metres.

RMSE at horizon h is sqrt(mean over samples whose future reaches h of |p_hat - p|^2), the
CS-LSTM paper's definition, in metres. The NLL is the negative log of the mixture density
sum_c P(c) N(p | mu_c, Sigma_c) at each future point, averaged over the points that exist
(nats, positions in metres). The model's point prediction is the mean of its most probable
manoeuvre class.

The constant-velocity baseline extrapolates the last history interval (the same 5 Hz points
the network sees): p_hat(t + k s) = p(t) + k (p(t) - p(t - s)).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import torch
from torchmetrics import Metric

from unpred.utils.artefacts import atomic_write_text

HORIZONS_S = (1, 2, 3, 4, 5)
_LOG_2PI = math.log(2.0 * math.pi)
_RHO_LIMIT = 1.0 - 1e-6  # keeps log(1 - rho^2) finite where tanh saturates in float32


def bivariate_nll(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Negative log density of ``target (..., 2)`` under ``pred (..., 5)`` -> ``(...)``.

    -log N = log(2 pi) + log sx + log sy + 1/2 log(1 - rho^2)
             + (dx^2/sx^2 + dy^2/sy^2 - 2 rho dx dy / (sx sy)) / (2 (1 - rho^2))
    """
    dx = target[..., 0] - pred[..., 0]
    dy = target[..., 1] - pred[..., 1]
    sx, sy = pred[..., 2], pred[..., 3]
    rho = pred[..., 4].clamp(-_RHO_LIMIT, _RHO_LIMIT)
    one_minus = 1.0 - rho * rho
    ux, uy = dx / sx, dy / sy
    quad = (ux * ux + uy * uy - 2.0 * rho * ux * uy) / one_minus
    return _LOG_2PI + torch.log(sx) + torch.log(sy) + 0.5 * torch.log(one_minus) + 0.5 * quad


def softmax_bce(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """The reference's manoeuvre loss: ``BCELoss`` of the softmax against the one-hot labels.

    ``logits (B, C)``, ``labels (B,)`` int64 -> ``()``: the mean over all B x C entries of
    ``-(y log p + (1 - y) log(1 - p))`` with ``p = softmax(logits)``. Computed from the logits
    (``log(1 - p_c)`` is the log-sum-exp of the other logits minus that of all), so it stays
    finite where the softmax saturates; needs C >= 2.
    """
    c = logits.shape[1]
    log_p = torch.log_softmax(logits, dim=1)
    diagonal = torch.eye(c, dtype=torch.bool, device=logits.device)
    others = logits[:, None, :].expand(-1, c, -1).masked_fill(diagonal, -math.inf)
    log_not = torch.logsumexp(others, dim=2) - torch.logsumexp(logits, dim=1, keepdim=True)
    y = torch.nn.functional.one_hot(labels, c).to(logits.dtype)
    return -(y * log_p + (1.0 - y) * log_not).mean()


def mixture_nll(pred: torch.Tensor, log_prob: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-point mixture NLL: ``pred (B, C, F, 5)``, ``log_prob (B, C)``, ``target (B, F, 2)``.

    Returns ``(B, F)``.
    """
    log_density = log_prob[:, :, None] - bivariate_nll(pred, target[:, None])
    return -torch.logsumexp(log_density, dim=1)


def most_probable(pred: torch.Tensor, log_prob: torch.Tensor) -> torch.Tensor:
    """The prediction of each sample's most probable class: ``(B, C, F, 5)`` -> ``(B, F, 5)``."""
    best = log_prob.argmax(dim=1)
    return pred[torch.arange(pred.shape[0], device=pred.device), best]


def mixture_mean(pred: torch.Tensor, log_prob: torch.Tensor) -> torch.Tensor:
    """The mixture's mean position: ``(B, C, F, 5)``, ``(B, C)`` -> ``(B, F, 2)``."""
    weight = torch.softmax(log_prob, dim=1)
    return (weight[:, :, None, None] * pred[..., :2]).sum(dim=1)


def masked_mse(mean: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared distance over the points that exist: ``(B, F, 2)``, ``(B, F)`` -> ``()``."""
    sq = ((mean - target) ** 2).sum(dim=-1)
    return (sq * mask).sum() / mask.sum().clamp(min=1)


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values (B, F)`` where ``mask (B, F)`` -> ``()``."""
    return (values * mask).sum() / mask.sum().clamp(min=1)


def constant_velocity(hist: torch.Tensor, future_len: int) -> torch.Tensor:
    """Constant-velocity futures from histories ``(B, T, 2)`` -> ``(B, F, 2)``."""
    last = hist[:, -1]
    step = hist[:, -1] - hist[:, -2]
    k = torch.arange(1, future_len + 1, device=hist.device, dtype=hist.dtype)
    return last[:, None, :] + k[None, :, None] * step[:, None, :]


def horizon_steps(rate_hz: float, future_len: int) -> dict[int, int]:
    """Index of the future point at each whole-second horizon that fits: {1: 4, ..., 5: 24}."""
    steps = {h: round(h * rate_hz) - 1 for h in HORIZONS_S}
    return {h: i for h, i in steps.items() if 0 <= i < future_len}


class HorizonMetrics(Metric):
    """Sums over an epoch (and over processes under DDP) for RMSE and NLL per future point."""

    full_state_update = False

    def __init__(self, future_len: int, rate_hz: float) -> None:
        super().__init__()
        self.future_len = future_len
        self.rate_hz = rate_hz
        zeros = torch.zeros(future_len, dtype=torch.float64)
        for name in ("sse", "cv_sse", "nll", "count"):
            self.add_state(name, default=zeros.clone(), dist_reduce_fx="sum")

    def update(
        self,
        mean: torch.Tensor,
        cv_mean: torch.Tensor,
        nll: torch.Tensor,
        target: torch.Tensor,
        mask: torch.Tensor,
    ) -> None:
        """``mean``, ``cv_mean``, ``target`` ``(B, F, 2)``; ``nll``, ``mask`` ``(B, F)``."""
        m = mask.to(torch.float64)
        self.sse += (((mean - target) ** 2).sum(-1).double() * m).sum(0)
        self.cv_sse += (((cv_mean - target) ** 2).sum(-1).double() * m).sum(0)
        self.nll += (nll.double() * m).sum(0)
        self.count += m.sum(0)

    def compute(self) -> dict[str, torch.Tensor]:
        """``rmse_{h}s``, ``cv_rmse_{h}s`` per horizon, ``nll`` over all points, ``nll_{h}s``."""
        count = self.count.clamp(min=1)
        rmse = torch.sqrt(self.sse / count)
        cv = torch.sqrt(self.cv_sse / count)
        nll = self.nll / count
        out = {"nll": self.nll.sum() / self.count.sum().clamp(min=1)}
        for h, i in horizon_steps(self.rate_hz, self.future_len).items():
            out[f"rmse_{h}s"] = rmse[i]
            out[f"cv_rmse_{h}s"] = cv[i]
            out[f"nll_{h}s"] = nll[i]
        out["points"] = self.count.sum()
        return out


def metrics_to_json(metrics: dict[str, Any]) -> dict[str, Any]:
    """Tensors to floats, sorted keys."""
    out: dict[str, Any] = {}
    for key in sorted(metrics):
        value = metrics[key]
        out[key] = float(value) if isinstance(value, (torch.Tensor, float, int)) else value
    return out


def write_metrics(path: str | Path, metrics: dict[str, Any]) -> None:
    """Write the evaluation atomically as JSON."""
    atomic_write_text(path, json.dumps(metrics_to_json(metrics), indent=2) + "\n")
