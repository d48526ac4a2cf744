"""What a DDM-based model believes about the tyres, per surface, and how far a dataset drives them.

    python scripts/tyre_parameters.py --registry R --model dyn-ddm-re-c --dataset pybullet-mixed

For windows of the dataset whose whole history lies on one surface, the physical parameters that the model's
DDM base estimates from the history (through its Physics Guard): median and 5th / 95th percentiles per
surface. Then, per surface, how much of the dataset is near the grip limit (|a_y| above 0.7 μ g) or
sliding (sideslip above 5° and 15°). A diagnostic for a model whose ice is wrong in closed loop
(docs/results.md): a base that estimates asphalt's tyres on ice leaves all of ice to what is learned on top.
"""

from __future__ import annotations

import argparse

import numpy as np
import pyarrow.parquet as pq
import torch

from s2s.core import conventions as cv
from s2s.core.artifacts import DATASET
from s2s.core.dynamics.models import load_model
from s2s.core.dynamics.physics import GUARD, DeepDynamics
from s2s.core.dynamics.windows import Steps, Windows
from s2s.core.registry import Registry

G = 9.81  # m/s²
NEAR_LIMIT = 0.7  # share of μ g counted as "near the grip limit"
SURFACE_MU = {cv.ASPHALT: cv.ASPHALT_MU, cv.ICE: cv.ICE_MU}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--registry", default="registry")
    parser.add_argument("--model", default="dyn-ddm-re-c", help="a ddm or ddm-re-c dynamics ref")
    parser.add_argument("--dataset", default="pybullet-mixed", help="a dataset ref with both surfaces")
    parser.add_argument("--windows", type=int, default=3000, help="windows per surface")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    registry = Registry(args.registry)
    model = load_model(registry.get(args.model, kind="dynamics").root)
    base = model if isinstance(model, DeepDynamics) else getattr(model, "base", None)
    if not isinstance(base, DeepDynamics):
        raise SystemExit(f"{args.model}: not a model with a DDM base")
    table = pq.read_table(registry.get(args.dataset, kind="dataset").path(DATASET.data))
    windows = Windows.build(Steps.from_table(table), model.spec.horizon)
    rng = np.random.default_rng(args.seed)
    for surface, name in enumerate(cv.SURFACES):
        ends = windows.ends[windows.on_surface(surface)]
        ends = rng.choice(ends, min(args.windows, len(ends)), replace=False)
        history = torch.as_tensor(windows.gather(ends)[0], dtype=torch.float32)
        with torch.no_grad():
            params = base.parameters_from(history)
        print(f"{name}: {len(ends)} windows")
        for key, _, _ in GUARD:
            p5, p50, p95 = np.percentile(params[key].numpy(), [5, 50, 95])
            print(f"  {key:14s} median {p50:10.3f}   p5 {p5:10.3f}   p95 {p95:10.3f}")
    print_limits(table)


def print_limits(table) -> None:  # noqa: ANN001 — a pyarrow table of the dataset schema
    surface = table.column("surface").to_numpy()
    lateral_g = np.abs(table.column("ay").to_numpy()) / G
    vx, vy = table.column("vx").to_numpy(), table.column("vy").to_numpy()
    sideslip_deg = np.degrees(np.abs(np.arctan2(vy, np.maximum(vx, 1.0))))
    for sid, mu in SURFACE_MU.items():
        on = surface == sid
        near = np.mean(lateral_g[on] > NEAR_LIMIT * mu)
        print(f"{cv.SURFACES[sid]}: {on.sum()} rows; |a_y| > {NEAR_LIMIT} μ g: {near:.1%}; "
              f"sideslip > 5°: {np.mean(sideslip_deg[on] > 5):.1%}, > 15°: {np.mean(sideslip_deg[on] > 15):.1%}")


if __name__ == "__main__":
    main()
