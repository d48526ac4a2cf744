"""Open-loop error of dynamics models on one dataset's held-out episodes: the same split (seed, validation
fraction) and the same metric as `s2s distill`, so a model can be scored on data it was not distilled from —
e.g. before and after re-distillation, on the states a policy drove into (`s2s collect --policy`).

    python scripts/open_loop.py --registry R --dataset pybullet-mixed-p-rec-mixed dyn-ddm-re-c dyn-ddm-re-c-r1

Prints one row per model: ADE@10 / FDE@10 (m) on asphalt windows, on ice windows and on windows in which the
surface changes (conditional models), and constant velocity's.
"""

from __future__ import annotations

import argparse

import numpy as np

from s2s.core.artifacts import DATASET, DatasetMeta
from s2s.core.data.dataset import read_parquet
from s2s.core.dynamics.evaluation import held_out_errors
from s2s.core.dynamics.models import load_model
from s2s.core.dynamics.sources import combine
from s2s.core.dynamics.windows import Windows
from s2s.core.registry import Registry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="+", help="dynamics artifacts (refs)")
    parser.add_argument("--registry", default="registry")
    parser.add_argument("--dataset", required=True, help="dataset ref whose held-out episodes are scored")
    parser.add_argument("--seed", type=int, default=0, help="the split's seed (distill's --seed)")
    parser.add_argument("--validation-fraction", type=float, default=0.2)
    parser.add_argument("--windows", type=int, default=4000, help="most windows per surface")
    parser.add_argument("--maneuver", help="score only the held-out episodes driven by this maneuver, e.g. "
                                           "policy (the rows `s2s collect --policy` drove)")
    args = parser.parse_args()
    registry = Registry(args.registry)
    dataset = registry.get(args.dataset, kind="dataset")
    dt = 1.0 / DatasetMeta.of(dataset).control_hz
    table = read_parquet(dataset.path(DATASET.data), source=dataset.ref)
    sources = combine([table], args.validation_fraction, args.seed)
    held_out = sources.val[0]
    if args.maneuver:
        episodes = table.column("episode").to_numpy()
        other = np.unique(episodes[table.column("maneuver").to_numpy(zero_copy_only=False) != args.maneuver])
        held_out = np.setdiff1d(held_out, other)
    print(f"{dataset.ref}: held-out episodes {len(held_out)} (seed {args.seed}"
          + (f", {args.maneuver} only)" if args.maneuver else ")"))
    print("| model | " + " | ".join(f"{g} ADE@10 / FDE@10 (m)" for g in GROUPS) + " | windows |")
    print("|---|" + "---|" * (len(GROUPS) + 1))
    for ref in args.models:
        model = load_model(registry.get(ref, kind="dynamics").root)
        windows = Windows.build(sources.steps, model.spec.horizon)
        m, _ = held_out_errors(model, windows, held_out, dt, args.windows, args.seed)
        print(f"| {ref} | " + " | ".join(_cell(m, g, "") for g in GROUPS) + " | "
              + " / ".join(str(m.get(f"{PREFIX[g]}eval_windows", "–")) for g in GROUPS) + " |")
        if ref == args.models[-1]:
            print("| constant velocity | " + " | ".join(_cell(m, g, "cv_") for g in GROUPS) + " | |")


GROUPS = ("asphalt", "ice", "transition")  # held_out_errors' window groups
PREFIX = {"asphalt": "", "ice": "ice_", "transition": "transition_"}


def _cell(metrics: dict, group: str, who: str) -> str:
    key = f"{PREFIX[group]}{who}"
    if f"{key}ade10_m" not in metrics:
        return "–"
    return f"{metrics[f'{key}ade10_m']:.3f} / {metrics[f'{key}fde10_m']:.3f}"


if __name__ == "__main__":
    main()
