"""Distillation wall time and open-loop accuracy per model family on one dataset.

    python bench/distill_time.py --registry PATH --dataset REF [--models bicycle ddm …] [--out FILE.jsonl]

Trains each family with the default `s2s distill` config (its 14-minute training budget included) into the
given registry and prints one JSON line per model: wall time of the whole stage, training minutes, epochs,
why training stopped, and SSDE / ADE@10 / FDE@10 beside the constant-velocity baseline.
"""

from __future__ import annotations

import argparse
import json
import time

from s2s.core.artifacts import DYNAMICS
from s2s.core.dynamics.families import NAMES as FAMILIES
from s2s.core.registry import Registry
from s2s.core.stages.distill import DistillConfig, run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--registry", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--models", nargs="+", default=list(FAMILIES))
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    registry = Registry(args.registry)
    for family in args.models:
        start = time.perf_counter()
        version = run(DistillConfig(model=family, dataset=args.dataset, name=f"bench-{family}"), registry,
                      show_progress=False)
        training = json.loads(version.path(DYNAMICS.training).read_text())
        m = version.metrics
        line = json.dumps({"model": family, "stage_wall_min": round((time.perf_counter() - start) / 60, 2),
                           "train_min": m["train_minutes"], "epochs": m["epochs"], "stopped": training["stopped"],
                           "train_windows": m["train_windows"],
                           **{k: round(m[k], 4) for k in ("ssde_m", "ade10_m", "fde10_m", "cv_ssde_m",
                                                          "cv_ade10_m", "cv_fde10_m")}})
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as fh:
                fh.write(line + "\n")


if __name__ == "__main__":
    main()
