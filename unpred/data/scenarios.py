"""The lane-change scenario batch: padded tensors with masks, saved and loaded safely.

Notation: N scenarios, K action steps (70 for the 7 s window at 10 Hz), M = 4 neighbour slots.
Step k = 0..K indexes the states x_0..x_K of the window; action u_k moves x_k to x_{k+1}.
Everything is in the scenario frame (docs/method/conventions.md) translated so that the ego starts
at (0, 0); ``offset`` is the translation that was subtracted, so ``pos + offset`` is back in the
tracks table's frame.

Neighbour slots, in this order (``NEIGHBOUR_SLOTS``): preceding and following vehicle in the
original lane, preceding and following vehicle in the target lane.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import torch

from unpred.utils.artefacts import load_tensors, save_tensors

NEIGHBOUR_SLOTS = ("origin_preceding", "origin_following", "target_preceding", "target_following")
PRECEDING_SLOTS = (0, 2)
"""The two preceding vehicles of the TTC features phi_p and phi_pz."""
TARGET_FOLLOWER_SLOT = 3
"""The follower in the target lane of phi_f and phi_fz."""

_META_FIELDS = ("dataset", "period", "split")


@dataclass
class ScenarioBatch:
    """N lane-change scenarios.

    Tensor fields (float64 unless said):
    - ego_states: (N, K+1, 3) the human's states x_0..x_K: x, y, psi
    - ego_actions: (N, K, 2) the human's actions u_0..u_{K-1}: v (m/s), omega (rad/s);
      rolling them through the unicycle from x_0 gives ego_states
    - neighbour_pos: (N, M, K+1, 2) neighbour centre positions at steps 0..K (0 where masked)
    - neighbour_speed: (N, M, K+1) neighbour speeds (m/s)
    - neighbour_mask: (N, M, K+1) bool, True where the neighbour exists at that step
    - neighbour_ids: (N, M) int64 vehicle ids, -1 for an empty slot
    - target_line: (N, 2) (a, b) of the target-lane centreline x = a + b y
    - origin_line: (N, 2) (a, b) of the original lane's centreline
    - lane_width: (N,) w, mean distance between the two centrelines over the window (m)
    - desired_speed: (N,) v_d, mean speed of the neighbours over the window (m/s)
    - ego_ids: (N,) int64 ego vehicle ids
    - start_frame: (N,) int64 frame of x_0 in the tracks table
    - lc_frame: (N,) int64 frame at which the lane label changed
    - direction: (N,) int64, -1 for a change to the left, +1 to the right
    - offset: (N, 2) the subtracted translation (ego position at x_0 in the tracks frame)
    - z: (N, M, K+1) unpredictability of each neighbour at each step (zeros until computed)
    Plain fields: dataset, period (list[str] of length N), split (str).
    """

    ego_states: torch.Tensor
    ego_actions: torch.Tensor
    neighbour_pos: torch.Tensor
    neighbour_speed: torch.Tensor
    neighbour_mask: torch.Tensor
    neighbour_ids: torch.Tensor
    target_line: torch.Tensor
    origin_line: torch.Tensor
    lane_width: torch.Tensor
    desired_speed: torch.Tensor
    ego_ids: torch.Tensor
    start_frame: torch.Tensor
    lc_frame: torch.Tensor
    direction: torch.Tensor
    offset: torch.Tensor
    z: torch.Tensor
    dataset: list[str]
    period: list[str]
    split: str = ""

    def __post_init__(self) -> None:
        n, k1, _ = self.ego_states.shape
        assert self.ego_actions.shape == (n, k1 - 1, 2), self.ego_actions.shape
        m = self.neighbour_pos.shape[1]
        assert self.neighbour_pos.shape == (n, m, k1, 2), self.neighbour_pos.shape
        for name in ("neighbour_speed", "neighbour_mask", "z"):
            assert getattr(self, name).shape == (n, m, k1), (name, getattr(self, name).shape)
        assert self.neighbour_ids.shape == (n, m), self.neighbour_ids.shape
        assert len(self.dataset) == n and len(self.period) == n, "one dataset/period per scenario"

    @property
    def num_scenarios(self) -> int:
        return self.ego_states.shape[0]

    @property
    def horizon(self) -> int:
        """K, the number of action steps."""
        return self.ego_actions.shape[1]

    def __len__(self) -> int:
        return self.num_scenarios

    def tensor_fields(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _META_FIELDS}

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None):
        """Move every tensor to ``device``; cast floating tensors to ``dtype`` if given."""

        def move(t: torch.Tensor) -> torch.Tensor:
            if dtype is not None and t.is_floating_point():
                return t.to(device=device, dtype=dtype)
            return t.to(device=device)

        return replace(self, **{k: move(v) for k, v in self.tensor_fields().items()})

    def select(self, index: torch.Tensor | slice | list[int]) -> ScenarioBatch:
        """The scenarios at ``index`` (a slice, a list of positions or a boolean mask)."""
        if isinstance(index, slice):
            positions = list(range(self.num_scenarios))[index]
        else:
            index = torch.as_tensor(index)
            if index.dtype == torch.bool:
                index = torch.nonzero(index).flatten()
            positions = index.tolist()
        picked = {k: v[positions] for k, v in self.tensor_fields().items()}
        return replace(
            self,
            **picked,
            dataset=[self.dataset[i] for i in positions],
            period=[self.period[i] for i in positions],
        )

    def with_z(self, z: torch.Tensor) -> ScenarioBatch:
        """A copy whose unpredictability is ``z`` (N, M, K+1)."""
        return replace(self, z=z.to(self.z))

    @classmethod
    def concat(cls, batches: list[ScenarioBatch], split: str | None = None) -> ScenarioBatch:
        assert batches, "nothing to concatenate"
        tensors = {
            k: torch.cat([b.tensor_fields()[k] for b in batches])
            for k in batches[0].tensor_fields()
        }
        return cls(
            **tensors,
            dataset=[d for b in batches for d in b.dataset],
            period=[p for b in batches for p in b.period],
            split=batches[0].split if split is None else split,
        )

    def save(self, path: str | Path, fingerprint: str, extra_meta: dict[str, Any] | None = None):
        meta = {"dataset": self.dataset, "period": self.period, "split": self.split}
        meta.update(extra_meta or {})
        save_tensors(path, self.tensor_fields(), meta, fingerprint)

    @classmethod
    def load(
        cls, path: str | Path, expected_fingerprint: str | None = None
    ) -> tuple[ScenarioBatch, dict[str, Any]]:
        """Load a saved batch; raises ``StaleArtefactError`` if the fingerprint differs.

        Returns ``(batch, meta)``; ``meta`` holds what ``save`` got as ``extra_meta``.
        """
        tensors, meta, _ = load_tensors(path, expected_fingerprint)
        plain = {k: meta.pop(k) for k in _META_FIELDS}
        return cls(**tensors, **plain), meta
