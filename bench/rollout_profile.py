"""Where a rollout step's time goes: the dynamics model, the policy, each of the env's measurements, the rest.

    python bench/rollout_profile.py                         # trans, N = 4096
    python bench/rollout_profile.py --family ddm-re-c --rows 1024 --heap system

Runs the torchrl ``Collector`` as ``s2s train`` does (untrained model of the default distill size, policy
sampling actions) with a timer around each part, and prints one JSON line: milliseconds per step of each
part and of the whole, and the SPS. ``policy`` is the network's trunk (its heads and the action
sampling count as ``collector``); ``env_other`` is the env step outside the named parts (integration,
rewards, termination, history), ``collector`` what is left of the wall time (torchrl's bookkeeping, the
policy's heads and sampling). The timers add a few microseconds per call. Run it alone on the machine.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections import Counter
from collections.abc import Callable

import torch
from torchrl.collectors import Collector
from train_throughput import add_heap_option, emit, make_env

from s2s.core import heap
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.env import LearnedDynamicsEnv
from s2s.core.rl.ppo import torchrl_modules
from s2s.core.scenes.sets import generate_set

# the env's per-step measurements, by method name
ENV_PARTS = ("_projection", "_collisions", "_off_road", "_observation", "_record_finished")


def _timed(totals: Counter, name: str, fn: Callable) -> Callable:
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[name] += time.perf_counter() - start
    return wrapper


def instrument(env: LearnedDynamicsEnv, net: ActorCritic, totals: Counter) -> None:
    """Wrap the parts of one env and its policy network with timers adding into ``totals`` (seconds)."""
    for name in (*ENV_PARTS, "_step", "_reset"):
        setattr(env, name, _timed(totals, name, getattr(env, name)))
    env.model.forward = _timed(totals, "model", env.model.forward)
    net.features = _timed(totals, "policy", net.features)  # the trunk: all but the two small heads


def profile(family: str, rows: int, batches: int) -> dict:
    env = make_env(family, SceneBank.from_scenes(generate_set("train", 200), torch.device("cpu")), rows)
    net = ActorCritic(PolicySpec(env.obs_spec.ego_dim))
    totals: Counter = Counter()
    instrument(env, net, totals)
    frames = rows * 32
    collector = Collector(env, torchrl_modules(net, env).actor, frames_per_batch=frames,
                          total_frames=frames * (batches + 1), track_traj_ids=False,
                          auto_register_policy_transforms=False)
    wall, start = 0.0, time.perf_counter()
    for i, _ in enumerate(collector):
        if i == 0:  # the first batch warms up
            totals.clear()
        else:
            wall += time.perf_counter() - start
        start = time.perf_counter()
    collector.shutdown()
    steps = 32 * batches
    ms = Counter({name: 1e3 * seconds / steps for name, seconds in totals.items()})  # a part never run: 0
    parts = {"model": ms["model"], "policy": ms["policy"], **{name.lstrip("_"): ms[name] for name in ENV_PARTS}}
    parts["env_other"] = ms["_step"] + ms["_reset"] - ms["model"] - sum(ms[name] for name in ENV_PARTS)
    parts["collector"] = 1e3 * wall / steps - ms["_step"] - ms["_reset"] - ms["policy"]
    return {"what": "rollout_profile", "family": family, "rows": rows, "sps": round(rows * steps / wall),
            "step_ms": round(1e3 * wall / steps, 1), **{f"{k}_ms": round(v, 1) for k, v in parts.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--family", default="trans")
    parser.add_argument("--rows", type=int, default=4096, help="env rows N, a multiple of 4 (4 per world)")
    parser.add_argument("--batches", type=int, default=2, help="timed batches of 32 steps")
    parser.add_argument("--out", default=None)
    add_heap_option(parser)
    args = parser.parse_args()
    heap.configure(args.heap)
    emit({**profile(args.family, args.rows, args.batches), "heap": args.heap,
          "threads": torch.get_num_threads()}, args.out)


if __name__ == "__main__":
    main()
