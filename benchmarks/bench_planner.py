"""Benchmark: the batched planner against scipy L-BFGS-B run scenario by scenario.

Both maximise the same 7-feature reward (docs/method/features.md) on the same scenes in the same
process, with the same gradient (torch autograd of ``LinearReward.total``), the same start (constant
initial speed, zero turn rate), the same L-BFGS memory and the planner's stopping rule
(``--grad-test``, ``--grad-tol``; by default |dR/du|_inf <= 1e-6 sum_j |theta_j|, scipy stops
through its callback). The batched planner runs on ``--device``; the reference always runs on
the CPU.

Scenes are built here: N random highway lane changes of K = 70 steps (ego speed 8-28 m/s, left
or right, four neighbours that come and go, some of them weaving with a high z), with a
quintic lateral move for the human trajectory. The normaliser is fitted on the human
trajectories, as IRL would.

    .venv/bin/python benchmarks/bench_planner.py [--n 200] [--device cpu] [--json out.json]
        [--grad-test weights|relative] [--grad-tol 1e-6] [--former]

``--former`` runs the planner as it was before the Hessian preconditioner, the assembled
Hessian and the offset-free stopping test (``FORMER``), and both it and the reference stop on
the relative test |dR/du|_inf / max(1, |R|) <= grad_tol: the figures before those changes.

The reference runs on one thread: torch.set_num_threads(1) around it, and the OpenMP, OpenBLAS
and MKL pools of the process (numpy's and scipy's BLAS) are held to one thread before numpy and
torch load (otherwise the BLAS pool's spinning threads give scipy a second core).
``--threads`` sets the batched planner's torch threads (1 by default, the figure reported).
"""

from __future__ import annotations

import os

# thread pools read these when numpy and torch load, so they are set before those imports
for _pool in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_pool] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402
import scipy.optimize  # noqa: E402
import torch  # noqa: E402

from unpred.data.scenarios import ScenarioBatch  # noqa: E402
from unpred.data.tracks import DT  # noqa: E402
from unpred.planning.planner import (  # noqa: E402
    PlannerConfig,
    ScenarioObjective,
    plan,
    start_actions,
)
from unpred.reward.dynamics import rollout  # noqa: E402
from unpred.reward.features import (  # noqa: E402
    FEATURE_NAMES,
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
)
from unpred.reward.linear import LinearReward  # noqa: E402

M = 4
FORMER = {"grad_test": "relative", "hessian": "autograd", "preconditioner": "identity"}
"""The planner options that give the planner as it was before preconditioning (``--former``)."""
REFERENCE_MAX_ITER = 1000  # more than the planner's L-BFGS budget, so scipy is not cut short
THETA = (1.0, 2.0, 5.0, 1.5, 1.0, 1.0, 0.5)  # a plausible positive weighting of the 7 features


def human_lane_change(n: int, k: int, gen: torch.Generator):
    """x0 (n, 3), actions (n, K, 2), direction (n,), lane width (n,) of smooth lane changes."""
    f64 = torch.float64
    width = 3.5 + 0.4 * torch.rand(n, generator=gen, dtype=f64)
    direction = torch.where(torch.rand(n, generator=gen) < 0.5, -1, 1)
    v0 = 8.0 + 20.0 * torch.rand(n, generator=gen, dtype=f64)
    accel = 0.6 * torch.randn(n, generator=gen, dtype=f64)
    t = torch.arange(k + 1, dtype=f64) * DT
    # speed follows a smooth random acceleration profile; lateral move is a quintic
    speed = (v0[:, None] + accel[:, None] * t * torch.exp(-t / 4.0)).clamp_min(2.0)
    y = torch.cat([torch.zeros(n, 1, dtype=f64), torch.cumsum(speed[:, :-1] * DT, 1)], 1)
    start = 0.5 + 2.0 * torch.rand(n, 1, generator=gen, dtype=f64)
    length = 3.0 + 3.0 * torch.rand(n, 1, generator=gen, dtype=f64)
    s = ((t - start) / length).clamp(0.0, 1.0)
    x = direction[:, None] * width[:, None] * (10 * s**3 - 15 * s**4 + 6 * s**5)
    step = torch.stack([x.diff(dim=1), y.diff(dim=1)], -1)
    heading = torch.atan2(step[..., 1], step[..., 0])  # psi_0..psi_{K-1}
    v = step.norm(dim=-1) / DT
    omega = torch.cat([heading.diff(dim=1) / DT, torch.zeros(n, 1, dtype=f64)], 1)
    x0 = torch.stack([x[:, 0], y[:, 0], heading[:, 0]], -1)
    return x0, torch.stack([v, omega], -1), direction, width


def realistic_scenes(n: int = 200, k: int = 70, seed: int = 0) -> ScenarioBatch:
    """N lane-change scenarios of K steps with neighbours (see the module docstring)."""
    gen = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    x0, actions, direction, width = human_lane_change(n, k, gen)
    ego_states = torch.cat([x0[:, None], rollout(x0, actions)], 1)
    v_ego = actions[:, 0, 0]
    t = torch.arange(k + 1, dtype=f64) * DT
    # slots: origin preceding / following, target preceding / following
    lane = torch.stack([torch.zeros(n), torch.zeros(n), direction, direction], 1).to(f64)
    sign = torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=f64)
    gap = sign * (8.0 + 35.0 * torch.rand(n, M, generator=gen, dtype=f64))
    speed0 = v_ego[:, None] + 3.0 * torch.randn(n, M, generator=gen, dtype=f64)
    accel = 0.4 * torch.randn(n, M, generator=gen, dtype=f64)
    speed = (speed0[..., None] + accel[..., None] * t).clamp_min(1.0)  # (n, M, K+1)
    pos_y = gap[..., None] + torch.cumsum(speed * DT, -1) - speed[..., :1] * DT
    erratic = torch.rand(n, M, generator=gen) < 0.15
    amp = torch.where(erratic, 0.3 + 0.6 * torch.rand(n, M, generator=gen, dtype=f64), 0.0)
    period = 2.0 + 4.0 * torch.rand(n, M, generator=gen, dtype=f64)
    pos_x = lane[..., None] * width[:, None, None] + amp[..., None] * torch.sin(
        2 * math.pi * t / period[..., None]
    )
    mask = torch.rand(n, M, generator=gen) < 0.85
    # some neighbours leave or join part-way through the window
    cut = torch.randint(10, k, (n, M), generator=gen)
    late = torch.rand(n, M, generator=gen) < 0.15
    steps = torch.arange(k + 1)
    window = torch.where(late[..., None], steps >= cut[..., None], torch.ones(1, dtype=torch.bool))
    mask = mask[..., None] & window
    z_base = torch.where(erratic, 0.5 + 1.5 * torch.rand(n, M, generator=gen, dtype=f64), 0.1)
    z = (z_base[..., None] * (0.5 + torch.rand(n, M, k + 1, generator=gen, dtype=f64))) * mask
    pos = torch.stack([pos_x, pos_y], -1) * mask[..., None]
    present = mask.to(f64)
    desired = (speed * present).sum((1, 2)) / present.sum((1, 2)).clamp_min(1.0)
    desired = torch.where(present.sum((1, 2)) > 0, desired, v_ego)
    target_line = torch.stack(
        [
            direction * width + 0.1 * torch.randn(n, generator=gen, dtype=f64),
            0.002 * torch.randn(n, generator=gen, dtype=f64),
        ],
        -1,
    )
    return ScenarioBatch(
        ego_states=ego_states,
        ego_actions=actions,
        neighbour_pos=pos,
        neighbour_speed=speed * present,
        neighbour_mask=mask,
        neighbour_ids=torch.arange(n * M).reshape(n, M),
        target_line=target_line,
        origin_line=torch.zeros(n, 2, dtype=f64),
        lane_width=width,
        desired_speed=desired,
        ego_ids=torch.arange(n),
        start_frame=torch.zeros(n, dtype=torch.int64),
        lc_frame=torch.full((n,), 20, dtype=torch.int64),
        direction=direction.to(torch.int64),
        offset=torch.zeros(n, 2, dtype=f64),
        z=z,
        dataset=["bench"] * n,
        period=["t0"] * n,
        split="test",
    )


def fitted_reward(scene: ScenarioBatch) -> LinearReward:
    """The 7-feature reward with THETA and a normaliser fitted on the human trajectories."""
    config = FeatureConfig()
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    raw = compute_features(states, scene.ego_actions, scene, config)
    theta = torch.tensor(THETA, dtype=torch.float64)
    return LinearReward(theta, FEATURE_NAMES, config, FeatureNormaliser.fit(raw))


def _scipy_problem(sub: ScenarioBatch, reward: LinearReward, config: PlannerConfig):
    """(fun, stop) for scipy: -R and -dR/du of one scenario, and the planner's gradient stop.

    The objective is the planner's own (``ScenarioObjective``), so only the batching differs.
    """
    objective = ScenarioObjective(sub, reward)
    row = torch.zeros(1, dtype=torch.int64)
    scale = objective.grad_scale(row, config.grad_test)
    last: dict[str, np.ndarray | float] = {}

    def evaluate(u: np.ndarray) -> None:
        ut = torch.from_numpy(u.copy()).view(1, -1).requires_grad_(True)
        f = objective(ut, row)
        (g,) = torch.autograd.grad(f.sum(), ut)
        last["x"], last["f"], last["g"] = u.copy(), float(f.detach()), g.numpy().ravel()

    def fun(u: np.ndarray) -> tuple[float, np.ndarray]:
        evaluate(u)
        return -last["f"], -last["g"]

    def stop(intermediate_result: scipy.optimize.OptimizeResult) -> None:
        # same test as the batched planner, on the gradient at the accepted point
        if not np.array_equal(intermediate_result.x, last["x"]):
            evaluate(intermediate_result.x)
        if tested(last["f"], last["g"]) <= config.grad_tol:
            raise StopIteration

    def tested(f: float, g: np.ndarray) -> float:
        size = max(1.0, abs(f)) if scale is None else float(scale[0])
        return float(np.abs(g).max()) / size

    return fun, stop, tested


def scipy_plan(scene: ScenarioBatch, reward: LinearReward, max_iter: int, config: PlannerConfig):
    """Per-scenario L-BFGS-B; returns actions (N, K, 2), reward (N,), the planner's tested
    gradient ratio (N,) and iterations (N,)."""
    k = scene.horizon
    u0 = start_actions(scene, "initial_speed").reshape(len(scene), -1).numpy()
    out_u, out_f, out_rel, out_nit = [], [], [], []
    options = {"maxcor": config.history, "maxiter": max_iter, "gtol": 0.0, "ftol": 0.0}
    options["maxls"] = config.max_line_search
    for i in range(len(scene)):
        fun, stop, tested = _scipy_problem(scene.select([i]), reward, config)
        res = scipy.optimize.minimize(
            fun, u0[i], jac=True, method="L-BFGS-B", callback=stop, options=options
        )
        f, g = fun(res.x)
        out_u.append(res.x)
        out_f.append(-f)
        out_rel.append(tested(f, g))
        out_nit.append(res.nit)
    actions = torch.from_numpy(np.stack(out_u)).view(len(scene), k, 2)
    f64 = torch.float64
    return (
        actions,
        torch.tensor(out_f, dtype=f64),
        torch.tensor(out_rel, dtype=f64),
        torch.tensor(out_nit),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="scenarios")
    parser.add_argument("--k", type=int, default=70, help="steps per scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", help="device of the batched planner")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument(
        "--reference-n",
        type=int,
        default=0,
        help="run scipy on the first this many scenarios only (0 = all); its time is scaled to --n",
    )
    parser.add_argument(
        "--grad-test", default=PlannerConfig.grad_test, help="planner.grad_test of both"
    )
    parser.add_argument(
        "--grad-tol", type=float, default=PlannerConfig.grad_tol, help="planner.grad_tol of both"
    )
    parser.add_argument("--former", action="store_true", help="the former planner (FORMER)")
    parser.add_argument("--json", default=None, help="write the numbers to this path")
    parser.add_argument("--dump", default=None, help="torch.save per-scenario results here")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)

    scene = realistic_scenes(args.n, args.k, args.seed)
    reward = fitted_reward(scene)
    config = PlannerConfig(grad_tol=args.grad_tol, grad_test=args.grad_test)
    if args.former:
        config = replace(config, **FORMER)
    device = torch.device(args.device)

    dev_scene = scene.to(device)
    dev_reward = LinearReward(
        reward.theta.to(device), reward.features, reward.config, reward.normaliser
    )
    # warm-up (kernels, allocator, the first Hessian's tracing) on two scenes
    plan(dev_scene.select(slice(0, 2)), dev_reward, replace(config, precondition_after=1))
    if device.type == "cuda":
        torch.cuda.synchronize()
    start, cpu_start = time.perf_counter(), time.process_time()
    result = plan(dev_scene, dev_reward, config)
    if device.type == "cuda":
        torch.cuda.synchronize()
    batched_s = time.perf_counter() - start
    batched_cpu_s = time.process_time() - cpu_start

    n_ref = args.reference_n or args.n
    batched_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    reference_threads = torch.get_num_threads()
    start, cpu_start = time.perf_counter(), time.process_time()
    ref_u, ref_f, ref_rel, ref_nit = scipy_plan(
        scene.select(slice(0, n_ref)), reward, REFERENCE_MAX_ITER, config
    )
    reference_s = (time.perf_counter() - start) * args.n / n_ref
    reference_cpu_s = (time.process_time() - cpu_start) * args.n / n_ref
    torch.set_num_threads(batched_threads)

    ours_f = result.reward.cpu()[:n_ref]
    ours_states = result.states.cpu()[:n_ref]
    ref_states = torch.cat(
        [scene.ego_states[:n_ref, :1], rollout(scene.ego_states[:n_ref, 0], ref_u)], 1
    )
    gap = ((ours_states[..., :2] - ref_states[..., :2]).norm(dim=-1)).amax(dim=1)
    worse = ours_f < ref_f - 1e-9 * ref_f.abs().clamp_min(1.0)
    numbers = {
        "n_scenarios": args.n,
        "horizon": args.k,
        "device": str(device),
        "torch_threads": batched_threads,
        "reference_torch_threads": reference_threads,
        "blas_threads": int(os.environ["OPENBLAS_NUM_THREADS"]),
        "batched_seconds": batched_s,
        "reference_seconds": reference_s,
        "reference_scenarios_timed": n_ref,
        "batched_cpu_seconds": batched_cpu_s,
        "reference_cpu_seconds": reference_cpu_s,
        "planner_speedup": reference_s / batched_s,
        # process CPU time is not inflated by other jobs on a shared machine (CPU runs only)
        "planner_speedup_cpu_time": reference_cpu_s / batched_cpu_s,
        "planner_not_converged": int((~result.converged).sum()),
        "planner_polished": int(result.polished.sum()),
        "reference_not_converged": int((ref_rel > config.grad_tol).sum()),
        "former_planner": args.former,
        "grad_test": config.grad_test,
        "grad_tol": config.grad_tol,
        "max_relative_grad": float(result.relative_grad.max()),
        "max_scaled_grad": float(result.scaled_grad.max()),
        "iterations_median": float(result.iterations.double().median()),
        "iterations_max": int(result.iterations.max()),
        "reference_iterations_median": float(ref_nit.double().median()),
        "reward_mean": float(ours_f.mean()),
        "reference_reward_mean": float(ref_f.mean()),
        "reward_max_deficit": float((ref_f - ours_f).max()),
        "scenarios_reward_worse": int(worse.sum()),
        "scenarios_reward_better": int((ref_f < ours_f - 1e-9 * ref_f.abs().clamp_min(1.0)).sum()),
        "trajectory_max_gap_m": float(gap.max()),
        "trajectory_median_gap_m": float(gap.median()),
    }
    for key, value in numbers.items():
        print(f"{key:30s} {value}")
    if args.dump:
        torch.save(
            {
                "reward": ours_f,
                "reference_reward": ref_f,
                "gap_m": gap,
                "polished": result.polished.cpu()[:n_ref],
                "iterations": result.iterations.cpu(),
                "reference_iterations": ref_nit,
            },
            args.dump,
        )
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(numbers, handle, indent=2)


if __name__ == "__main__":
    main()
