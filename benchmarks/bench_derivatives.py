"""Per-feature G and H: exact chain-rule assembly vs the torch.func reference, same data.

    python benchmarks/bench_derivatives.py [--n 200] [--k 70] [--form smooth] [--json PATH]

Builds N hand-made lane changes (ego at 5-30 m/s changing lane left or right within 2-5 s,
four neighbours at random gaps and speeds, some slots empty or leaving the window, z drawn
like a predictor's error), computes G (N, 7, 2K) and H (N, 7, 2K, 2K) of the 7 features with
both methods in one process, and prints the absolute seconds, the speed-up and the largest
relative difference. ``--json`` writes the figures; the speed-up is under ``derivatives_speedup``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.data.tracks import DT
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import FEATURE_NAMES, FeatureConfig, FeatureNormaliser, compute_features

LANE = 3.7


def lane_change_actions(gen: torch.Generator, n: int, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(n, K, 2) actions and (n,) directions (-1 left, +1 right): a smooth one-lane move
    (turn-rate doublet) starting at 0.5-2 s and lasting 2-5 s, at a drifting speed."""
    f64 = dict(dtype=torch.float64)
    speed = 5 + 25 * torch.rand(n, 1, generator=gen, **f64)
    drift = 0.02 * torch.randn(n, k, generator=gen, **f64).cumsum(1)
    v = speed * (1 + drift)
    direction = torch.where(torch.rand(n, generator=gen) < 0.5, -1, 1)
    start = 0.5 + 1.5 * torch.rand(n, 1, generator=gen, **f64)
    length = 2 + 3 * torch.rand(n, 1, generator=gen, **f64)
    t = torch.arange(k, **f64)[None] * DT
    phase = ((t - start) / length).clamp(0, 1)
    amp = 2 * math.pi * LANE / (speed * length**2)
    # Heading grows toward -x (left) for a positive turn rate when driving along +y.
    omega = -direction[:, None] * amp * torch.sin(2 * math.pi * phase) * (phase < 1) * (phase > 0)
    omega = omega + 0.005 * torch.randn(n, k, generator=gen, **f64)
    return torch.stack([v, omega], -1), direction


def make_scenarios(n: int, k: int, seed: int = 0) -> ScenarioBatch:
    """N realistic hand-made lane changes of K steps (see the module docstring)."""
    gen = torch.Generator().manual_seed(seed)
    f64 = dict(dtype=torch.float64)
    actions, direction = lane_change_actions(gen, n, k)
    x0 = torch.zeros(n, 3, **f64)
    x0[:, 2] = math.pi / 2 + 0.005 * torch.randn(n, generator=gen, **f64)
    states = torch.cat([x0[:, None], rollout(x0, actions)], 1)
    ego_speed = actions[:, :1, 0]
    target_x = direction.to(torch.float64) * LANE

    # Slots: origin preceding, origin following, target preceding, target following.
    ahead = torch.tensor([1.0, -1.0, 1.0, -1.0], **f64)
    lane_x = torch.stack([torch.zeros(n, **f64)] * 2 + [target_x] * 2, 1)  # (n, 4)
    gap = ahead * (4 + 40 * torch.rand(n, 4, generator=gen, **f64))
    speed = ego_speed + 3 * torch.randn(n, 4, generator=gen, **f64)
    speed = speed.clamp_min(0.0)
    t = torch.arange(k + 1, **f64) * DT
    sway = 0.2 * torch.randn(n, 4, 1, generator=gen, **f64) * torch.sin(t / 1.5)
    pos_x = lane_x[..., None] + sway
    pos_y = gap[..., None] + speed[..., None] * t  # the ego starts at y = 0
    pos = torch.stack([pos_x, pos_y], -1)  # (n, 4, K+1, 2)
    present = torch.rand(n, 4, generator=gen) < 0.9
    leave = torch.randint(k // 2, 2 * k, (n, 4, 1), generator=gen)
    mask = present[..., None] & (torch.arange(k + 1)[None, None] < leave)
    # Gamma(2, rate 4) as the sum of two exponentials: mean 0.5 m, mostly 0.05-1.5 m.
    uniform = torch.rand(2, n, 4, k + 1, generator=gen, **f64)
    z = -0.25 * torch.log(uniform).sum(0)
    line_b = 0.005 * torch.randn(n, generator=gen, **f64)
    return ScenarioBatch(
        ego_states=states,
        ego_actions=actions,
        neighbour_pos=pos * mask[..., None],
        neighbour_speed=speed[..., None].expand(n, 4, k + 1) * mask,
        neighbour_mask=mask,
        neighbour_ids=torch.arange(4 * n).reshape(n, 4),
        target_line=torch.stack([target_x, line_b], 1),
        origin_line=torch.stack([torch.zeros(n, **f64), line_b], 1),
        lane_width=torch.full((n,), LANE, **f64),
        desired_speed=(speed * present).sum(1) / present.sum(1).clamp_min(1),
        ego_ids=torch.arange(n),
        start_frame=torch.zeros(n, dtype=torch.int64),
        lc_frame=torch.full((n,), 20, dtype=torch.int64),
        direction=direction.to(torch.int64),
        offset=torch.zeros(n, 2, **f64),
        z=z * mask,
        dataset=["bench"] * n,
        period=["t0"] * n,
        split="train",
    )


def timed(fn) -> tuple[float, float, tuple[torch.Tensor, torch.Tensor]]:
    """Wall and CPU seconds of fn() and its result; with one thread, CPU seconds are the
    better figure on a shared machine, where wall time also counts other people's work."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - wall, time.process_time() - cpu, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--k", type=int, default=70)
    parser.add_argument("--form", default="smooth", choices=["smooth", "paper"])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0: leave as is)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    scenes = make_scenarios(args.n, args.k)
    config = FeatureConfig(form=args.form)
    actions = scenes.ego_actions
    states = rollout(scenes.ego_states[:, 0], actions)
    normaliser = FeatureNormaliser.fit(compute_features(states, actions, scenes, config))

    def run(method: str, part: ScenarioBatch):
        return feature_derivatives(
            part, part.ego_actions, config, normaliser, FEATURE_NAMES, method=method
        )

    # Warm both paths up (torch.func's first call imports and traces a lot).
    for method in ("assembly", "reference"):
        run(method, scenes.select(slice(0, 2)))
    t_fast, cpu_fast, (g_fast, h_fast) = timed(lambda: run("assembly", scenes))
    t_ref, cpu_ref, (g_ref, h_ref) = timed(lambda: run("reference", scenes))
    rel_g = ((g_fast - g_ref).abs().amax(-1) / g_ref.abs().amax(-1).clamp_min(1e-300)).max().item()
    rel_h = (
        (
            (h_fast - h_ref).flatten(2).abs().amax(-1)
            / h_ref.flatten(2).abs().amax(-1).clamp_min(1e-300)
        )
        .max()
        .item()
    )
    figures = {
        "n_scenarios": args.n,
        "horizon": args.k,
        "features": len(FEATURE_NAMES),
        "form": args.form,
        "threads": torch.get_num_threads(),
        "device": str(actions.device),
        "assembly_s": t_fast,
        "reference_s": t_ref,
        "assembly_cpu_s": cpu_fast,
        "reference_cpu_s": cpu_ref,
        "derivatives_speedup": t_ref / t_fast,
        "derivatives_speedup_cpu": cpu_ref / cpu_fast,
        "max_rel_diff_G": rel_g,
        "max_rel_diff_H": rel_h,
    }
    print(
        f"G, H of {len(FEATURE_NAMES)} features, {args.n} scenarios, K={args.k}, form={args.form}, "
        f"torch threads={torch.get_num_threads()}\n"
        f"              wall s    cpu s\n"
        f"  assembly  {t_fast:8.3f} {cpu_fast:8.3f}\n"
        f"  reference {t_ref:8.3f} {cpu_ref:8.3f}\n"
        f"  speed-up  {t_ref / t_fast:8.1f}x {cpu_ref / cpu_fast:7.1f}x\n"
        f"  max relative difference G {rel_g:.1e}, H {rel_h:.1e}"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
