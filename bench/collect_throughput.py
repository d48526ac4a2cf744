"""Collect throughput: simulated seconds per wall second, and the projected time for the paper's 8 h.

    python bench/collect_throughput.py [--duration 5m] [--workers 1 2] [--no-raw-log] [--executor local ray]

Runs `s2s collect`'s stage on a temporary registry for each executor and worker count (mixed layout) and
prints one JSON line per run: wall time, sim-s per s, physics steps per s, and the wall time 8 h of driving
would take. With ``ray`` the wall time includes starting and stopping a local Ray instance.
"""

from __future__ import annotations

import argparse
import itertools
import json
import tempfile
import time
from pathlib import Path

from s2s.core.parallel import EXECUTORS, LOCAL
from s2s.core.registry import Registry
from s2s.core.stages.collect import CollectConfig, run

PAPER_HOURS = 8.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", default="5m", help="simulated time per run (per layout)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--no-raw-log", action="store_true", help="skip the 200 Hz MCAP logs")
    parser.add_argument("--executor", nargs="+", default=[LOCAL], choices=EXECUTORS)
    args = parser.parse_args()
    for executor, workers in itertools.product(args.executor, args.workers):
        with tempfile.TemporaryDirectory() as tmp:
            cfg = CollectConfig(duration=args.duration, workers=workers, raw_log=not args.no_raw_log)
            start = time.perf_counter()
            version = run(cfg, Registry(Path(tmp) / "registry"), show_progress=False, executor=executor)
            wall = time.perf_counter() - start
            sim_rate = cfg.duration_s / wall
            print(json.dumps({
                "executor": executor, "workers": workers, "raw_log": cfg.raw_log, "sim_s": cfg.duration_s,
                "wall_s": round(wall, 1),
                "sim_s_per_s": round(sim_rate, 1), "physics_steps_per_s": round(sim_rate * cfg.rates.physics_hz),
                "projected_8h_min": round(PAPER_HOURS * 3600 / sim_rate / 60, 1),
                "dataset_mb": round(version.size / 1e6, 1)}), flush=True)


if __name__ == "__main__":
    main()
