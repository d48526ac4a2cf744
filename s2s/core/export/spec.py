"""What an export artifact tells a user who has neither s2s nor torch: ``spec.json`` and ``README.md``."""

from __future__ import annotations

from typing import Any

from s2s.core.export.formats import FORMATS, OPSET
from s2s.core.policy.step import PolicyStep, inputs_of, outputs_of
from s2s.core.sim import VehicleParams

FORMAT = "s2s.export/1"


def spec_json(step: PolicyStep, fmt: str, model_file: str, source: str, dt: float, vehicle: VehicleParams,
              check: dict[str, Any]) -> dict[str, Any]:
    """The model's contract: its file and runtime, every input and output (shape, fields, units, frame), the
    control period, the car its commands are for, and how closely it reproduced the bundle."""
    k = step.observation.waypoints
    return {
        "format": FORMAT, "kind": "policy", "source": source,
        "model": {"file": model_file, "format": fmt, "runtime": FORMATS[fmt].runtime,
                  **({"opset": OPSET} if fmt == "onnx" else {})},
        "inputs": [t.to_dict(k) for t in inputs_of(step.observation)],
        "outputs": [t.to_dict(k) for t in outputs_of(step.gaussian)],
        "control_period_s": dt, "waypoints": k,
        "observation": step.observation.to_dict(), "steering_envelope": step.envelope.to_dict(),
        "car": {"max_steer_rad": vehicle.max_steer_rad, "max_steer_rate_rad_s": vehicle.max_steer_rate_rad_s,
                "max_drive_torque_nm": vehicle.max_drive_torque_nm, "max_power_w": vehicle.max_power_w,
                "max_brake_torque_nm": vehicle.max_brake_torque_nm, "wheelbase_m": vehicle.wheelbase_m,
                "body_length_m": vehicle.body_length_m, "body_width_m": vehicle.body_width_m},
        "check": check,
    }


def readme(spec: dict[str, Any]) -> str:
    """``README.md``: driving with the model from a car's state and a reference path, nothing else needed."""
    model, car, k, dt = spec["model"], spec["car"], spec["waypoints"], spec["control_period_s"]
    rows = "\n".join(f"| `{t['name']}` | {_shape(t)} | {', '.join(_fields(t))} | {t['frame']} | {t['doc']} |"
                     for t in spec["inputs"])
    outs = "\n".join(f"| `{t['name']}` | {_shape(t)} | {', '.join(_fields(t))} | {t['doc']} |"
                     for t in spec["outputs"])
    names = [t["name"] for t in spec["inputs"]]
    check = spec["check"]
    return f"""# Exported policy: {spec['source']}

`{model['file']}` ({model['format']}, runs with `{model['runtime']}`) is the policy's whole control step:
the observation built from the inputs below, its normalisation, the network, tanh of the Gaussian's mean
and the speed-dependent steering envelope. Call it every {dt} s and hold its command until the next call.
Batch dimension B is dynamic; every tensor is float32. `spec.json` says the same for a program.

## Inputs

| name | shape | fields (units) | frame | what |
|---|---|---|---|---|
{rows}

Building them from your car and your path:

- **state**: world pose of the car's centre of gravity (x, y in m; yaw in rad, counter-clockwise from +x) and its
  body-frame velocities (vx forward, vy left, m/s; yaw rate, rad/s).
- **reference**: project the car onto your reference path (arc length s). Take the points a car driving the path at
  its reference speed would reach {dt} s, {2 * dt:g} s, … {k * dt:g} s after passing s — {k} points, each
  (x, y, heading, reference speed) in the world frame. The reference does not run ahead of a car that is behind.
- **last_action** (if listed): the command you applied over the last period — this model's previous output;
  zeros at the start.
- **surface** (if listed): 1 where the road under the car is ice, else 0.

## Outputs

| name | shape | fields | what |
|---|---|---|---|
{outs}

- `tau` in [-1, 1]: > 0 drive torque, a fraction of {car['max_drive_torque_nm']:g} N·m at the wheels (power-limited to
  {car['max_power_w'] / 1e3:g} kW); < 0 brake torque, a fraction of {car['max_brake_torque_nm']:g} N·m.
- `delta` in [-1, 1]: road-wheel angle `delta × {car['max_steer_rad']}` rad (left positive), reached at most at
  {car['max_steer_rate_rad_s']} rad/s; the envelope already limits it at speed.

{_snippet(model["format"], model["file"], names)}

## Checked

On {check['observations']:,} observations ({check['recorded']:,} recorded in {check['checked_on']}, {check['sampled']:,}
sampled), the largest difference from the policy bundle's own actions was {check['max_abs_error']:.2e}
(tolerance {check['tolerance']:g}).
"""


def _fields(tensor: dict[str, Any]) -> list[str]:
    fields = tensor["fields"]
    return [f"{n} ({u})" if u not in ("1", "-") else n for n, u in zip(fields["names"], fields["units"])]


def _shape(tensor: dict[str, Any]) -> str:
    return "[" + ", ".join(str(d) for d in tensor["shape"]) + "]"


def _snippet(fmt: str, file: str, names: list[str]) -> str:
    """How to call the model from Python, for its format."""
    if fmt == "onnx":
        feeds = ", ".join(f'"{n}": {n}' for n in names)
        return f"""## Minimal use (Python, onnxruntime)

```python
import numpy as np, onnxruntime as ort
session = ort.InferenceSession("{file}")
# one car: each input with a batch of 1, float32 — shapes as in the table above
action = session.run(["action"], {{{feeds}}})[0][0]   # [tau, delta]
```"""
    return f"""## Minimal use (Python, TorchScript; libtorch's `torch::jit::load` in C++ likewise)

```python
import torch
model = torch.jit.load("{file}")
# one car: each input a float32 tensor with a batch of 1, in this order — shapes as in the table above
out = model({", ".join(names)})   # action [1, 2]: tau, delta (with --gaussian: (action, loc, scale))
```"""
