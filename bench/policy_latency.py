"""Latency of a policy's control step on one thread: torch eager (what `s2s deploy` runs), TorchScript, onnxruntime.

    python bench/policy_latency.py                       # default policy size, full observation
    python bench/policy_latency.py --obs speed --calls 5000 --out latency.jsonl

The step is the whole of it (s2s.core.policy.step): for one car, packing the car's state, size, previous
command and the 10 reference points into arrays (what the deploy loop does every period), then the model —
observation features, normalisation, network, tanh, steering envelope. For a batch of 64 the arrays are
given. Weights are drawn, not trained (training does not change the arithmetic). Prints one JSON line per
runtime and batch, p50 / p95 in milliseconds, and the largest difference of its actions from torch eager.
Run it alone on the machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from s2s.core.export.check import sampled
from s2s.core.export.formats import FORMATS, Loaded
from s2s.core.policy.bundle import Policy
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.policy.step import CAR_SIZE, LAST, REFERENCE, STATE, Eager, PolicyStep, step_inputs
from s2s.core.tracking.actuation import SteeringEnvelope
from s2s.core.tracking.observation import ObservationSpec

DT = 0.1


def _policy(obs: str) -> Policy:
    torch.manual_seed(0)
    observation = ObservationSpec(obs)
    net = ActorCritic(PolicySpec(observation.ego_dim)).eval()
    return Policy(net, observation, DT, {"steering": SteeringEnvelope(lateral_g=0.5).to_dict()})


def _one_car_call(run, step: PolicyStep, feeds: dict[str, np.ndarray], i: int):  # noqa: ANN001, ANN202
    """One deploy-loop call: arrays packed from car ``i``'s values, then the model."""
    row = {name: value[i] for name, value in feeds.items()}
    return run(step_inputs(step, row[STATE.name], row[CAR_SIZE.name], row[REFERENCE.name], row.get(LAST.name)))


def _time(call, calls: int, warmup: int) -> np.ndarray:  # noqa: ANN001
    for _ in range(warmup):
        call()
    times = np.empty(calls)
    for k in range(calls):
        began = time.perf_counter()
        call()
        times[k] = time.perf_counter() - began
    return times * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--obs", default="full", choices=("full", "speed"))
    parser.add_argument("--calls", type=int, default=3000)
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--out", type=Path, help="also append the JSON lines to this file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    step = PolicyStep(_policy(args.obs)).eval()
    inputs = sampled(step, DT, 64, seed=0).feeds
    eager = Eager(step)
    with tempfile.TemporaryDirectory() as folder:
        runtimes = {"torch": eager}
        for fmt, spec in FORMATS.items():
            path = Path(folder) / f"model.{fmt}"
            spec.write(step, path)
            runtimes[fmt] = Loaded(fmt, path, step.inputs, step.outputs[0], threads=1)
        lines = []
        for name, run in runtimes.items():
            error = float(np.abs(run(inputs) - eager(inputs)).max())
            single = _time(lambda: _one_car_call(run, step, inputs, 0), args.calls, args.warmup)
            batch = _time(lambda: run(inputs), args.calls, args.warmup)
            for rows, times in ((1, single), (64, batch)):
                lines.append({"runtime": name, "batch": rows, "obs": args.obs,
                              "p50_ms": round(float(np.median(times)), 4),
                              "p95_ms": round(float(np.percentile(times, 95)), 4), "calls": args.calls,
                              "max_abs_diff_from_torch": error, "threads": 1})
    for line in lines:
        print(json.dumps(line))
    if args.out:
        with args.out.open("a") as fh:
            fh.writelines(json.dumps(line) + "\n" for line in lines)


if __name__ == "__main__":
    main()
