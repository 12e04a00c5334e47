"""CS-LSTM, convolutional social pooling LSTM (Deo & Trivedi 2018), as a plain ``nn.Module``.

Notation: B targets, T = 16 history points (3 s at 5 Hz, the current one last), E neighbours in
the batch (all grids together), G = lanes x cells = 3 x 13 grid cells, F = 25 future points
(0.2 s ... 5.0 s), C = number of manoeuvre classes decoded (6 = 3 lateral x 2 longitudinal, or 1
for the manoeuvre-free variant).

The forward pass is split into the pieces the unpredictability measure reuses:
``encode`` (one history -> one encoding, the expensive part on a CPU), ``context`` (social
tensor + convolutional pooling + target encoding -> 112 features), ``maneuver_logits`` and
``decode`` (any number of the F steps; the decoder LSTM is causal, so the first s steps of a
full decode equal an s-step decode).

Output per future step: ``(mu_x, mu_y, sigma_x, sigma_y, rho)``, metres, sigmas positive
(exp), rho in (-1, 1) (tanh).

``cv_residual`` (default on): the decoder's mean outputs are added to the constant-velocity
extrapolation of the target's last history interval, ``mu_k = k * (h_T - h_{T-1}) + out_k``;
the layers are the reference ones, only the meaning of the two mean outputs changes. Why: in
metres the reference network must learn ``mu ~ v t`` (up to 150 m at 5 s) from scratch, which
takes far more Adam steps than a CPU budget of about a thousand; as a residual (with the mean
rows of the output layer initialised to zero) the untrained network predicts constant velocity
and training spends its steps on what constant velocity misses. ``cv_residual: false`` gives
the reference parametrisation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from unpred.utils.errors import ConfigError


@dataclass(frozen=True)
class CSLSTMArchitecture:
    """Layer sizes and variant switches (``predictor.model``; defaults: the reference
    architecture of docs/method/predictor.md)."""

    input_embedding: int = 32  # Linear(2, .) + LeakyReLU(0.1) on each history point
    encoder_size: int = 64  # shared history encoder LSTM
    dyn_embedding: int = 32  # Linear(encoder_size, .) on the target's encoding
    soc_conv: int = 64  # Conv2d(encoder_size, ., 3) on the (encoder_size, 13, 3) social tensor
    conv_3x1: int = 16  # Conv2d(soc_conv, ., (3, 1)), then MaxPool((2, 1))
    decoder_size: int = 128  # decoder LSTM
    use_maneuvers: bool = True  # False: the manoeuvre-free variant
    cv_residual: bool = True  # means are offsets from constant velocity (False: reference;
    # needed to learn within a CPU budget, see the module docstring)
    num_lat: int = 3  # keep, left, right
    num_lon: int = 2  # normal, brake


@dataclass(frozen=True)
class CSLSTMConfig(CSLSTMArchitecture):
    """The architecture plus the input and output sizes, which the sampling fixes
    (:meth:`unpred.predictor.samples.SamplingConfig` grid and horizon)."""

    grid_lanes: int = 3  # left, own, right lane
    grid_cells: int = 13  # longitudinal cells
    future_len: int = 25  # decoded points

    def __post_init__(self) -> None:
        if self.grid_lanes != 3:
            raise ConfigError(
                f"predictor.model.grid_lanes={self.grid_lanes}: the 3-wide convolution of "
                "CS-LSTM needs exactly 3 lanes (left, own, right)"
            )
        if self.grid_cells < 5:
            raise ConfigError(f"predictor.model.grid_cells={self.grid_cells}: need at least 5")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def soc_embedding(self) -> int:
        """Size of the pooled social tensor: 16 x 5 = 80 for the 13 x 3 grid."""
        rows = self.grid_cells - 2 - 2  # Conv2d 3x3, then Conv2d 3x1
        rows = rows // 2 + 1  # MaxPool (2, 1) with padding (1, 0)
        return self.conv_3x1 * rows

    @property
    def context_size(self) -> int:
        return self.soc_embedding + self.dyn_embedding

    @property
    def num_classes(self) -> int:
        """C, the manoeuvre combinations ``decode_all`` returns."""
        return self.num_lat * self.num_lon if self.use_maneuvers else 1


class CSLSTM(nn.Module):
    """The CS-LSTM network; see the module docstring for the shapes."""

    def __init__(self, config: CSLSTMConfig | None = None) -> None:
        super().__init__()
        self.config = config or CSLSTMConfig()
        c = self.config
        self.ip_emb = nn.Linear(2, c.input_embedding)
        self.enc_lstm = nn.LSTM(c.input_embedding, c.encoder_size, batch_first=True)
        self.dyn_emb = nn.Linear(c.encoder_size, c.dyn_embedding)
        self.soc_conv = nn.Conv2d(c.encoder_size, c.soc_conv, 3)
        self.conv_3x1 = nn.Conv2d(c.soc_conv, c.conv_3x1, (3, 1))
        self.soc_maxpool = nn.MaxPool2d((2, 1), padding=(1, 0))
        dec_in = c.context_size + (c.num_lat + c.num_lon if c.use_maneuvers else 0)
        self.dec_lstm = nn.LSTM(dec_in, c.decoder_size, batch_first=True)
        self.op = nn.Linear(c.decoder_size, 5)
        self.op_lat = nn.Linear(c.context_size, c.num_lat)
        self.op_lon = nn.Linear(c.context_size, c.num_lon)
        self.act = nn.LeakyReLU(0.1)
        if c.cv_residual:
            # The untrained network predicts constant velocity exactly; training adds to it.
            nn.init.zeros_(self.op.weight[:2])
            nn.init.zeros_(self.op.bias[:2])

    @property
    def grid_size(self) -> int:
        return self.config.grid_lanes * self.config.grid_cells

    def encode(self, hist: torch.Tensor) -> torch.Tensor:
        """Encode histories ``(B, T, 2)`` (metres, relative to a reference point) -> ``(B, 64)``."""
        _, (h, _) = self.enc_lstm(self.act(self.ip_emb(hist)))
        return h[-1]

    def context(
        self, target_enc: torch.Tensor, nbr_enc: torch.Tensor, nbr_index: torch.Tensor
    ) -> torch.Tensor:
        """Social pooling and the target's own encoding -> ``(B, 112)``.

        ``target_enc (B, 64)``, ``nbr_enc (E, 64)``; ``nbr_index (E,)`` int64 is the flat cell of
        each neighbour, ``b * G + lane * cells + cell`` (lane 0 = left, cell 0 = furthest
        behind). Empty cells hold zeros, as in the reference implementation.
        """
        c = self.config
        b = target_enc.shape[0]
        flat = target_enc.new_zeros(b * self.grid_size, nbr_enc.shape[1])
        flat = flat.index_copy(0, nbr_index, nbr_enc)
        soc = flat.view(b, c.grid_lanes, c.grid_cells, -1).permute(0, 3, 2, 1)  # (B, 64, 13, 3)
        soc = self.soc_maxpool(self.act(self.conv_3x1(self.act(self.soc_conv(soc)))))
        hist = self.act(self.dyn_emb(target_enc))
        return torch.cat((soc.reshape(b, -1), hist), dim=1)

    def tap_projections(self, enc: torch.Tensor) -> torch.Tensor:
        """Each encoding ``(U, 64)`` through each tap of the first social conv: ``(U, 3, 3, 64)``.

        ``[u, dr, lane]`` is what a history in ``lane`` contributes to the conv output row
        ``cell - dr``; see ``context_sparse``.
        """
        return torch.einsum("oirl,ui->urlo", self.soc_conv.weight, enc)

    def context_sparse(
        self,
        target_enc: torch.Tensor,
        taps: torch.Tensor,
        nbr_tap: torch.Tensor,
        nbr_query: torch.Tensor,
        nbr_cell: torch.Tensor,
    ) -> torch.Tensor:
        """``context`` computed from the occupied cells only -> ``(B, 112)``.

        ``target_enc (B, 64)``; ``taps (U, 3, 3, 64)`` from ``tap_projections``; per neighbour
        ``nbr_tap (E,)`` its row in ``taps``, ``nbr_query (E,)`` its target and ``nbr_cell (E,)``
        its cell ``lane * cells + cell``. The first convolution of a mostly empty grid is a sum
        over its occupied cells, and a history's tap projections serve every grid it is in.
        Equal to ``context`` up to float rounding.
        """
        c = self.config
        b = target_enc.shape[0]
        rows = c.grid_cells - 2
        cell, lane = nbr_cell % c.grid_cells, nbr_cell // c.grid_cells
        out = target_enc.new_zeros(b * rows, taps.shape[-1])
        for dr in range(3):
            row = cell - dr
            ok = (row >= 0) & (row < rows)
            out.index_add_(0, nbr_query[ok] * rows + row[ok], taps[nbr_tap[ok], dr, lane[ok]])
        out = self.act(out + self.soc_conv.bias)
        soc = out.view(b, rows, -1).permute(0, 2, 1).unsqueeze(-1)  # (B, 64, 11, 1)
        soc = self.soc_maxpool(self.act(self.conv_3x1(soc)))
        hist = self.act(self.dyn_emb(target_enc))
        return torch.cat((soc.reshape(b, -1), hist), dim=1)

    def maneuver_logits(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Lateral ``(B, 3)`` and longitudinal ``(B, 2)`` logits (softmax gives probabilities)."""
        return self.op_lat(ctx), self.op_lon(ctx)

    def decode(
        self,
        ctx: torch.Tensor,
        velocity: torch.Tensor,
        lat: torch.Tensor | None = None,
        lon: torch.Tensor | None = None,
        steps: int | None = None,
    ) -> torch.Tensor:
        """Decode ``steps`` (default F) future points -> ``(B, steps, 5)``.

        ``velocity (B, 2)`` is the target's last history step (``last_step``), used with
        ``cv_residual``. ``lat (B, 3)`` and ``lon (B, 2)`` are one-hot manoeuvres (required
        with manoeuvres, ignored without).
        """
        steps = self.config.future_len if steps is None else steps
        assert 1 <= steps <= self.config.future_len, steps
        if self.config.use_maneuvers:
            assert lat is not None and lon is not None, "manoeuvre one-hots are required"
            ctx = torch.cat((ctx, lat, lon), dim=1)
        h, _ = self.dec_lstm(ctx.unsqueeze(1).expand(-1, steps, -1))
        out = output_activation(self.op(h))
        if not self.config.cv_residual:
            return out
        k = torch.arange(1, steps + 1, device=out.device, dtype=out.dtype)
        cv = k[None, :, None] * velocity[:, None, :]
        return torch.cat((out[..., :2] + cv, out[..., 2:]), dim=-1)

    @staticmethod
    def last_step(hist: torch.Tensor) -> torch.Tensor:
        """The last history interval ``(B, 2)`` of target histories ``(B, T, 2)``."""
        return hist[:, -1] - hist[:, -2]

    def encode_batch(
        self, hist: torch.Tensor, nbrs: torch.Tensor, nbr_index: torch.Tensor
    ) -> torch.Tensor:
        """Target histories ``(B, T, 2)`` and neighbour histories ``(E, T, 2)`` -> ``(B, 112)``."""
        return self.context(self.encode(hist), self.encode(nbrs), nbr_index)

    def forward(
        self,
        hist: torch.Tensor,
        nbrs: torch.Tensor,
        nbr_index: torch.Tensor,
        lat: torch.Tensor | None = None,
        lon: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Training pass, decoding the given (true) manoeuvres.

        Returns ``pred (B, F, 5)``, ``lat_logits (B, 3)``, ``lon_logits (B, 2)``.
        """
        ctx = self.encode_batch(hist, nbrs, nbr_index)
        lat_logits, lon_logits = self.maneuver_logits(ctx)
        return self.decode(ctx, self.last_step(hist), lat, lon), lat_logits, lon_logits

    def forward_shared(
        self,
        hist: torch.Tensor,
        target_slot: torch.Tensor,
        nbr_slot: torch.Tensor,
        nbr_query: torch.Tensor,
        nbr_cell: torch.Tensor,
        lat: torch.Tensor | None = None,
        lon: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``forward`` from distinct histories, each encoded once (``history_reference: own``).

        ``hist (U, T, 2)``; ``target_slot (B,)`` the row of each target; per neighbour
        ``nbr_slot (E,)`` its row, ``nbr_query (E,)`` its target and ``nbr_cell (E,)`` its cell
        (:class:`~unpred.predictor.samples.SharedBatch`). The social tensor goes through
        ``context_sparse``. Equal to ``forward`` on the expanded batch up to float rounding, in
        value and in gradient.
        """
        enc = self.encode(hist)
        ctx = self.context_sparse(
            enc[target_slot], self.tap_projections(enc), nbr_slot, nbr_query, nbr_cell
        )
        lat_logits, lon_logits = self.maneuver_logits(ctx)
        velocity = self.last_step(hist[target_slot])
        return self.decode(ctx, velocity, lat, lon), lat_logits, lon_logits

    def decode_all(
        self, ctx: torch.Tensor, velocity: torch.Tensor, steps: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Decode every manoeuvre class (``velocity (B, 2)`` as in ``decode``).

        Returns ``pred (B, C, steps, 5)`` and ``log_prob (B, C)``, the log probability of each
        class (lateral x longitudinal, class ``lon * num_lat + lat``; 0 without manoeuvres).
        """
        c = self.config
        b = ctx.shape[0]
        if not c.use_maneuvers:
            return self.decode(ctx, velocity, steps=steps).unsqueeze(1), ctx.new_zeros(b, 1)
        lat_logits, lon_logits = self.maneuver_logits(ctx)
        lat_lp = torch.log_softmax(lat_logits, dim=1)
        lon_lp = torch.log_softmax(lon_logits, dim=1)
        lat_ids = torch.arange(c.num_lat, device=ctx.device).repeat(c.num_lon)
        lon_ids = torch.arange(c.num_lon, device=ctx.device).repeat_interleave(c.num_lat)
        n = lat_ids.numel()
        # Every class is decoded in one batched pass of B * C rows.
        ctx_rep = ctx.repeat_interleave(n, dim=0)
        lat_oh = nn.functional.one_hot(lat_ids, c.num_lat).to(ctx).repeat(b, 1)
        lon_oh = nn.functional.one_hot(lon_ids, c.num_lon).to(ctx).repeat(b, 1)
        vel_rep = velocity.repeat_interleave(n, dim=0)
        pred = self.decode(ctx_rep, vel_rep, lat_oh, lon_oh, steps).view(b, n, -1, 5)
        log_prob = lat_lp[:, lat_ids] + lon_lp[:, lon_ids]
        return pred, log_prob

    def predict(
        self, hist: torch.Tensor, nbrs: torch.Tensor, nbr_index: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Evaluation pass: ``pred (B, C, F, 5)`` and ``log_prob (B, C)``."""
        return self.decode_all(self.encode_batch(hist, nbrs, nbr_index), self.last_step(hist))


def output_activation(raw: torch.Tensor) -> torch.Tensor:
    """``(..., 5)`` raw outputs -> means, positive sigmas (exp) and a correlation (tanh)."""
    mu = raw[..., 0:2]
    sigma = torch.exp(raw[..., 2:4])
    rho = torch.tanh(raw[..., 4:5])
    return torch.cat((mu, sigma, rho), dim=-1)
