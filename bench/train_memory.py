"""Resident memory of PPO training, iteration by iteration: does it stay flat?

    python bench/train_memory.py                          # trans, N = 1024 (s2s train's default size)
    python bench/train_memory.py --family bicycle --rows 256 --warmup 50 --iterations 200 --out memory.jsonl

Runs ``train_ppo`` as ``s2s train`` does (a checkpoint every ``ppo.checkpoint_every`` iterations, here into
a temporary folder) on generated train scenes, with an untrained model of the default distill size, and
prints one JSON line every ``--every`` iterations and a summary (MiB throughout):

    {"what": "rss", "iteration": …, "rss_mib": …, "peak_mib": …, "wall_s": …}
    {"what": "memory", "family": …, "rows": …, "rss_mean_mib": …, "growth_mib": …, "growth_pct": …,
     "slope_mib_per_iteration": …, "band_pct": …, "peak_mib": …, "torch": …, "threads": …, "heap": …}

Over the readings from iteration ``--warmup`` on (each taken after an iteration's update): their mean,
the least-squares slope, ``growth`` = slope × measured iterations (and as % of the mean), ``band_pct`` the
largest distance of one reading from the mean (%); ``peak_mib`` is the process's high-water mark (VmHWM).
Linux only: it reads /proc/self/status.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from train_throughput import add_heap_option, emit, make_env

from s2s.core import heap
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.ppo import PPOSettings, TrainingState, save_training, train_ppo
from s2s.core.scenes.sets import generate_set


def memory_mib() -> tuple[float, float]:
    """(resident, peak resident) of this process, MiB."""
    lines = Path("/proc/self/status").read_text().splitlines()
    fields = dict(line.split(":", 1) for line in lines if line.startswith("Vm"))
    return tuple(int(fields[k].split()[0]) / 1024 for k in ("VmRSS", "VmHWM"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--family", default="trans")
    parser.add_argument("--rows", type=int, default=1024, help="env rows N, a multiple of 4 (4 per world)")
    parser.add_argument("--iterations", type=int, default=200, help="measured iterations, after the warm-up")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--every", type=int, default=10, help="read the resident memory this often")
    parser.add_argument("--out", default=None)
    add_heap_option(parser)
    args = parser.parse_args()
    heap.configure(args.heap)
    if args.rows % 4 or args.iterations < 2 * args.every:
        parser.error("--rows must be a multiple of 4 and --iterations at least twice --every")
    torch.manual_seed(0)
    env = make_env(args.family, SceneBank.from_scenes(generate_set("train", 200), torch.device("cpu")), args.rows)
    net = ActorCritic(PolicySpec(env.obs_spec.ego_dim))
    settings = PPOSettings()
    optimizer = torch.optim.Adam(net.parameters(), lr=settings.lr)
    total = args.warmup + args.iterations
    readings: dict[int, float] = {}
    started = time.monotonic()

    def on_iteration(row: dict) -> None:
        i = row["iteration"]
        if i >= args.warmup and (i - args.warmup) % args.every == 0:
            rss, peak = memory_mib()
            readings[i] = rss
            emit({"what": "rss", "iteration": i, "rss_mib": round(rss, 1), "peak_mib": round(peak, 1),
                    "wall_s": round(time.monotonic() - started, 1)}, args.out)

    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = Path(tmp) / "checkpoint.pt"
        train_ppo(env, net, settings, env.rows * settings.rollout_steps * total, TrainingState(), optimizer,
                  save_checkpoint=lambda state: save_training(checkpoint, net, optimizer, state, env),
                  on_iteration=on_iteration)
    emit({"what": "memory", "family": args.family, "rows": env.rows, "warmup": args.warmup,
          "iterations": args.iterations, **_flatness(readings, args.iterations),
          "peak_mib": round(memory_mib()[1], 1), "torch": torch.__version__, "threads": torch.get_num_threads(),
          "heap": args.heap}, args.out)


def _flatness(readings: dict[int, float], iterations: int) -> dict[str, float]:
    """Mean, least-squares growth and largest relative deviation of RSS readings by iteration."""
    x, y = np.array(list(readings), dtype=float), np.array(list(readings.values()))
    mean, slope = float(y.mean()), float(np.polyfit(x, y, 1)[0])
    return {"rss_mean_mib": round(mean, 1), "growth_mib": round(slope * iterations, 1),
            "growth_pct": round(100 * slope * iterations / mean, 2), "slope_mib_per_iteration": round(slope, 3),
            "band_pct": round(100 * float(np.abs(y - mean).max()) / mean, 2)}


if __name__ == "__main__":
    main()
