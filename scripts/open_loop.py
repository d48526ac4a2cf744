"""Open-loop error of dynamics models on one dataset's held-out episodes: the same split (seed, validation
fraction) and the same metric as `s2s distill`, so a model can be scored on data it was not distilled from —
e.g. before and after re-distillation, on the states a policy drove into (`s2s collect --policy`).

    python scripts/open_loop.py --registry R --dataset pybullet-mixed-p-rec-mixed dyn-ddm-re-c dyn-ddm-re-c-r1

Prints one row per model: ADE@10 / FDE@10 (m) on asphalt and on ice windows, and constant velocity's.
"""

from __future__ import annotations

import argparse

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
    args = parser.parse_args()
    registry = Registry(args.registry)
    dataset = registry.get(args.dataset, kind="dataset")
    dt = 1.0 / DatasetMeta.of(dataset).control_hz
    sources = combine([read_parquet(dataset.path(DATASET.data), source=dataset.ref)], args.validation_fraction,
                      args.seed)
    print(f"{dataset.ref}: held-out episodes {len(sources.val[0])} (seed {args.seed})")
    print("| model | asphalt ADE@10 / FDE@10 (m) | ice ADE@10 / FDE@10 (m) | windows asphalt / ice |")
    print("|---|---|---|---|")
    for ref in args.models:
        model = load_model(registry.get(ref, kind="dynamics").root)
        windows = Windows.build(sources.steps, model.spec.horizon)
        m, _ = held_out_errors(model, windows, sources.val[0], dt, args.windows, args.seed)
        ice = f"{m['ice_ade10_m']:.3f} / {m['ice_fde10_m']:.3f}" if "ice_ade10_m" in m else "–"
        print(f"| {ref} | {m['ade10_m']:.3f} / {m['fde10_m']:.3f} | {ice} | {m['eval_windows']} / "
              f"{m.get('ice_eval_windows', '–')} |")
        if ref == args.models[-1]:
            cv_ice = f"{m['ice_cv_ade10_m']:.3f} / {m['ice_cv_fde10_m']:.3f}" if "ice_cv_ade10_m" in m else "–"
            print(f"| constant velocity | {m['cv_ade10_m']:.3f} / {m['cv_fde10_m']:.3f} | {cv_ice} | |")


if __name__ == "__main__":
    main()
