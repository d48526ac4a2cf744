"""How strongly each dynamics model answers a change of steering, against the high-fidelity car's log.

On a dataset's windows where the steering command changes (|Δδ| > 0.05, normalised), each model predicts
the next step from the logged history and command; the ratio of its predicted change of yaw rate to the
logged one (least squares through zero), by speed band, is its steering-response gain: 1 is the car's, 0.5
a model that turns at half strength — and teaches its policy to steer twice as hard as the car needs.

    python scripts/yaw_response.py --registry /tmp/dev/registry --dataset pybullet-asphalt dyn-bicycle dyn-ddm
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from s2s.core.artifacts import DATASET
from s2s.core import conventions as cv
from s2s.core.data.dataset import read_parquet
from s2s.core.dynamics.base import DynamicsModel
from s2s.core.dynamics.models import load_model
from s2s.core.dynamics.windows import Steps, Windows
from s2s.core.registry import Registry

SPEED_BANDS = ((5.0, 12.0), (12.0, 20.0), (20.0, 35.0))  # m/s
MIN_STEER_CHANGE = 0.05  # normalised command change that counts as a transient
MIN_WINDOWS = 50


def response_gains(model: DynamicsModel, steps: Steps) -> list[tuple[float, float, int, float]]:
    """``(low, high, windows, gain)`` per speed band with enough windows."""
    windows = Windows.build(steps, model.spec.horizon)
    history, action, surface, target = windows.gather(windows.ends)
    state = steps.state[windows.ends]
    speed = np.hypot(state[:, cv.VX], state[:, cv.VY])
    change = action[:, cv.ACTION.index("delta")] - history[:, -1, cv.HISTORY.index("prev_delta")]
    rows = []
    for low, high in SPEED_BANDS:
        mask = (speed > low) & (speed < high) & (np.abs(change) > MIN_STEER_CHANGE) & (surface == cv.ASPHALT)
        if mask.sum() < MIN_WINDOWS:
            continue
        with torch.no_grad():
            predicted = model(torch.as_tensor(history[mask], dtype=torch.float32),
                              torch.as_tensor(action[mask], dtype=torch.float32),
                              torch.as_tensor(surface[mask]) if model.conditional else None).numpy()
        turn = cv.DELTA.index("dyaw_rate")
        logged, model_says = target[mask, turn], predicted[:, turn]
        rows.append((low, high, int(mask.sum()), float((model_says * logged).sum() / (logged * logged).sum())))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="+", help="dynamics artifacts (refs)")
    parser.add_argument("--registry", default="registry")
    parser.add_argument("--dataset", required=True, help="dataset artifact (ref)")
    args = parser.parse_args()
    registry = Registry(args.registry)
    dataset = registry.get(args.dataset, kind="dataset")
    steps = Steps.from_table(read_parquet(dataset.path(DATASET.data), source=dataset.ref))
    print("| model | speed (m/s) | windows | yaw-rate response gain (model / car) |\n|---|---|---|---|")
    for ref in args.models:
        model = load_model(registry.get(ref, kind="dynamics").root)
        for low, high, count, gain in response_gains(model, steps):
            print(f"| {ref} | {low:.0f}–{high:.0f} | {count} | {gain:.2f} |")


if __name__ == "__main__":
    main()
