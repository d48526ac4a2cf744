"""Throughput of the learned-dynamics env and of PPO training, with FLOPs and the share of matmul peak.

    python bench/train_throughput.py                                  # every family, N = 256 / 1024 / 4096
    python bench/train_throughput.py --families trans --sizes 4096 --ppo-iterations 6 --out bench.jsonl
    python bench/train_throughput.py --heap system                    # glibc's heap defaults, for comparison

Untrained models of the default `s2s distill` sizes stand in for distilled ones (same FLOPs). Prints one
JSON line per measurement:

    {"what": "peak", ...}      fp32 matmul GFLOP/s of this machine (2048², best of 5)
    {"what": "rollout", ...}   collector steps/s with the policy sampling actions: env + model + policy
    {"what": "ppo", ...}       end-to-end PPO steps/s (collect + GAE + update), time split, FLOPs per step

``sps`` counts env rows stepped (a collector's frames); ``agent_sps`` only rows that drove a vehicle.
Run it alone on the machine: other busy processes distort small-op timings.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from s2s.core import heap
from s2s.core.dynamics.base import ModelSpec
from s2s.core.dynamics.families import NAMES as FAMILIES
from s2s.core.dynamics.models import make_model
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.env import EnvSettings, LearnedDynamicsEnv
from s2s.core.rl.ppo import PPOSettings, TrainingState, ppo_loss, torchrl_modules, train_ppo
from s2s.core.rl.surface import SurfaceSchedule
from s2s.core.scenes.sets import generate_set
from s2s.core.tracking.observation import ObservationSpec


def matmul_peak_gflops(size: int = 2048, repeats: int = 5) -> float:
    a, b = torch.randn(size, size), torch.randn(size, size)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def make_env(family: str, bank: SceneBank, rows: int) -> LearnedDynamicsEnv:
    model = make_model(ModelSpec(family))
    schedule = SurfaceSchedule("mixed" if model.conditional else "asphalt")
    return LearnedDynamicsEnv(model, bank, EnvSettings(worlds=rows // 4, agents_per_world=4), ObservationSpec(),
                              schedule)


def flops_per_step(env: LearnedDynamicsEnv, net: ActorCritic) -> dict[str, float]:
    """FLOPs of one env step (the dynamics model) and one policy forward, per row (the attention products
    included: s2s's layers are written out, core.attention)."""
    td = env.reset()
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        net(td["ego"], td["waypoints"])
    policy = counter.get_total_flops() / env.rows
    td["action"] = torch.zeros(env.rows, 2)
    counter = FlopCounterMode(display=False)
    with counter:
        env.step(td)
    return {"model_flops": counter.get_total_flops() / env.rows, "policy_flops": policy}


def rollout(family: str, bank: SceneBank, rows: int, batches: int) -> dict:
    from torchrl.collectors import Collector

    env = make_env(family, bank, rows)
    net = ActorCritic(PolicySpec(env.obs_spec.ego_dim))
    frames = rows * 32
    collector = Collector(env, torchrl_modules(net, env).actor, frames_per_batch=frames,
                          total_frames=frames * (batches + 1), track_traj_ids=False,
                          auto_register_policy_transforms=False)
    times, start = [], time.perf_counter()
    for i, _ in enumerate(collector):
        if i:  # the first batch warms up
            times.append(time.perf_counter() - start)
        start = time.perf_counter()
    collector.shutdown()
    flops = flops_per_step(make_env(family, bank, rows), net)
    sps = frames / min(times)
    return {"what": "rollout", "family": family, "rows": rows, "sps": round(sps), **flops,
            "gflops": round(sps * (flops["model_flops"] + flops["policy_flops"]) / 1e9, 2)}


def ppo(family: str, bank: SceneBank, rows: int, iterations: int, share_trunk: bool) -> dict:
    env = make_env(family, bank, rows)
    net = ActorCritic(PolicySpec(env.obs_spec.ego_dim))
    settings = PPOSettings(share_trunk=share_trunk)
    optimizer = torch.optim.Adam(net.parameters(), lr=settings.lr)
    frames = rows * settings.rollout_steps
    state = train_ppo(env, net, settings, frames * (iterations + 1), TrainingState(), optimizer)
    timed = state.curve[1:]  # the first iteration warms up
    wall = sum(r["collect_s"] + r["update_s"] for r in timed)
    update_flops = _update_flops(env, net, settings)
    return {"what": "ppo", "family": family, "rows": rows, "share_trunk": share_trunk,
            "sps": round(frames * len(timed) / wall),
            "agent_sps": round(sum(r["agent_steps"] for r in timed) / wall),
            "collect_share": round(sum(r["collect_s"] for r in timed) / wall, 3),
            "update_flops_per_step": update_flops,
            "update_gflops": round(update_flops * frames * len(timed) / sum(r["update_s"] for r in timed) / 1e9, 2)}


def _update_flops(env: LearnedDynamicsEnv, net: ActorCritic, settings: PPOSettings) -> float:
    """FLOPs of the PPO update (all epochs) per collected step, counted on one minibatch."""
    modules = torchrl_modules(net, env)
    loss_fn = ppo_loss(modules, settings)
    td = env.reset()
    with torch.no_grad():
        modules.actor(td)
    td["advantage"] = torch.randn(env.rows, 1)
    td["value_target"] = torch.randn(env.rows, 1)
    counter = FlopCounterMode(display=False)
    with counter:
        losses = loss_fn(td)
        (losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]).backward()
    return counter.get_total_flops() / env.rows * settings.epochs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--families", nargs="+", default=list(FAMILIES))
    parser.add_argument("--sizes", nargs="+", type=int, default=[256, 1024, 4096])
    parser.add_argument("--batches", type=int, default=3, help="timed rollout batches (32 steps each)")
    parser.add_argument("--ppo-rows", type=int, default=1024)
    parser.add_argument("--ppo-iterations", type=int, default=4, help="timed PPO iterations")
    parser.add_argument("--ppo-families", nargs="+", default=["bicycle", "trans"])
    parser.add_argument("--trunk", choices=["shared", "twice", "both"], default="both",
                        help="run the policy trunk once per minibatch (shared), per loss (twice), or compare")
    parser.add_argument("--out", default=None)
    add_heap_option(parser)
    args = parser.parse_args()
    heap.configure(args.heap)
    bank = SceneBank.from_scenes(generate_set("train", 200), torch.device("cpu"))
    lines = [{"what": "peak", "gflops": round(matmul_peak_gflops(), 1), "threads": torch.get_num_threads(),
              "heap": args.heap}]
    emit(lines[-1], args.out)
    peak = lines[0]["gflops"]
    for family in args.families:
        for rows in args.sizes:
            line = rollout(family, bank, rows, args.batches)
            emit({**line, "peak_share": round(line["gflops"] / peak, 4)}, args.out)
    trunks = {"shared": [True], "twice": [False], "both": [False, True]}[args.trunk]
    for family in args.ppo_families:
        for share in trunks:
            line = ppo(family, bank, args.ppo_rows, args.ppo_iterations, share)
            emit({**line, "update_peak_share": round(line["update_gflops"] / peak, 4)}, args.out)


def add_heap_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--heap", choices=heap.MODES, default=heap.DEFAULT,
                        help="the process's heap mode, as s2s --heap (s2s.core.heap)")


def emit(line: dict, out: str | None) -> None:
    text = json.dumps(line)
    print(text, flush=True)
    if out:
        with open(out, "a") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
