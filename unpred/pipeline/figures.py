"""The figures of an evaluation: snapshots, state bands per dataset, an animation."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.data.tracks import DT
from unpred.evaluation.plots import animate_scenario, plot_snapshot, plot_state_bands, save_figure
from unpred.pipeline.results import grouped
from unpred.pipeline.stages import Plans
from unpred.utils.errors import ConfigError
from unpred.utils.options import build


@dataclass(frozen=True)
class FiguresConfig:
    """The figures of an evaluation (``figures`` of evaluate.py).

    - split: the split drawn
    - scenarios: snapshots of this many scenarios, those with the most unpredictable neighbours
    - indices: ... and of these scenario indices of the split
    - snapshot_times_s: the times of the snapshots in each scenario
    - animate: a GIF of the first chosen scenario
    - models: the plans drawn in snapshots and the GIF (the state bands show every model)
    """

    split: str = "test"
    scenarios: int = 3
    indices: list[int] = field(default_factory=list)
    snapshot_times_s: list[float] = field(default_factory=lambda: [1.0, 3.0, 5.0])
    animate: bool = True
    models: list[str] = field(default_factory=lambda: ["baseline", "unpredictability"])


def chosen_scenarios(scenes: ScenarioBatch, count: int, extra: list[int]) -> list[int]:
    """The ``count`` scenarios with the largest z of any neighbour, then ``extra``."""
    peak = (scenes.z * scenes.neighbour_mask).amax(dim=(1, 2))
    top = torch.argsort(peak, descending=True)[: max(0, count)].tolist()
    return list(dict.fromkeys(top + [i for i in extra if 0 <= i < len(scenes)]))


def mirrored(states: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """States (N, K+1, 3) with the rows in ``mask`` mirrored about the y axis (x -> -x)."""
    out = states.clone()
    out[mask, :, 0] = -states[mask, :, 0]
    out[mask, :, 2] = torch.pi - states[mask, :, 2]
    return out


def drawn_plans(plans: Plans, models: list[str] | None) -> dict[str, torch.Tensor]:
    """The planned states (N, K+1, 3) of ``models`` (all when None), in that order."""
    if not models:
        return dict(plans.states)
    missing = [m for m in models if m not in plans.states]
    if missing:
        raise ConfigError(f"figures.models: no reward models {missing} (have {list(plans.states)})")
    return {m: plans.states[m] for m in models}


def write_figures(
    scenes: ScenarioBatch,
    plans: Plans,
    out_dir: Path,
    cfg: FiguresConfig | dict[str, Any],
    writer=None,
) -> list[Path]:
    """Snapshots and the animation of ``cfg.models``' plans; state bands of every model."""
    cfg = build(FiguresConfig, cfg, "figures")
    written = []
    k = scenes.horizon
    steps = [min(k, max(0, round(t / DT))) for t in cfg.snapshot_times_s]
    drawn = drawn_plans(plans, cfg.models)
    indices = chosen_scenarios(scenes, cfg.scenarios, list(cfg.indices))
    for index in indices:
        for step in steps:
            fig = plot_snapshot(scenes, index, drawn, step)
            if writer is not None:
                writer.add_figure(f"snapshots/scenario_{index}/t{step * DT:.1f}s", fig, close=False)
            written.append(
                save_figure(fig, out_dir / f"snapshot_{index:04d}_t{step * DT:04.1f}s.png")
            )
    # Left and right changes would cancel in the lateral mean: mirror the left ones.
    mirror = scenes.direction < 0
    human = mirrored(scenes.ego_states, mirror)
    planned = {m: mirrored(s, mirror) for m, s in plans.states.items()}
    for label, members in grouped(scenes, torch.arange(len(scenes))).items():
        fig = plot_state_bands(
            human[members],
            {m: s[members] for m, s in planned.items()},
            title=f"{label}, left changes mirrored",
        )
        if writer is not None:
            writer.add_figure(f"state_bands/{label}", fig, close=False)
        written.append(save_figure(fig, out_dir / f"state_bands_{label.replace(' ', '_')}.png"))
    if cfg.animate and indices:
        written.append(
            animate_scenario(scenes, indices[0], drawn, out_dir / f"scenario_{indices[0]:04d}.gif")
        )
    return written
