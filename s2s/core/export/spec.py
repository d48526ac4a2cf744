"""What an export artifact tells a user who has neither s2s nor torch: ``spec.json`` and ``README.md``."""

from __future__ import annotations

from typing import Any

from s2s.core.export.formats import FORMATS, OPSET
from s2s.core.export.dynamics import DELTA, DynamicsStep, inputs_of as dynamics_inputs
from s2s.core.policy.step import ACTION, PolicyStep, inputs_of, outputs_of
from s2s.core.sim import VehicleParams

FORMAT = "s2s.export/1"
# The onnxruntime call in each README's snippet ({feeds}: the input dict)
POLICY_CALL = f'action = session.run(["{ACTION.name}"], {{feeds}})[0][0]   # [tau, delta]'
DYNAMICS_CALL = f'delta = session.run(["{DELTA.name}"], {{feeds}})[0]   # [B, 6]'


def spec_json(step: PolicyStep, fmt: str, model_file: str, source: str, dt: float, vehicle: VehicleParams,
              check: dict[str, Any]) -> dict[str, Any]:
    """The model's contract: its file and runtime, every input and output (shape, fields, units, frame), the
    control period, the car its commands are for, and how closely it reproduced the bundle."""
    k = step.observation.waypoints
    return {
        "format": FORMAT, "kind": "policy", "source": source,
        "model": {"file": model_file, "format": fmt, "runtime": FORMATS[fmt].runtime,
                  **({"opset": OPSET} if fmt == "onnx" else {})},
        "inputs": [t.to_dict({"K": k}) for t in inputs_of(step.observation)],
        "outputs": [t.to_dict({"K": k}) for t in outputs_of(step.gaussian)],
        "control_period_s": dt, "waypoints": k,
        "observation": step.observation.to_dict(), "steering_envelope": step.envelope.to_dict(),
        "car": {"max_steer_rad": vehicle.max_steer_rad, "max_steer_rate_rad_s": vehicle.max_steer_rate_rad_s,
                "max_drive_torque_nm": vehicle.max_drive_torque_nm, "max_power_w": vehicle.max_power_w,
                "max_brake_torque_nm": vehicle.max_brake_torque_nm, "wheelbase_m": vehicle.wheelbase_m,
                "body_length_m": vehicle.body_length_m, "body_width_m": vehicle.body_width_m},
        "check": check,
    }


def dynamics_spec_json(step: DynamicsStep, fmt: str, model_file: str, source: str,
                       check: dict[str, Any]) -> dict[str, Any]:
    """An exported dynamics model's contract: file and runtime, inputs and outputs, history length and step."""
    model = step.model
    sizes = {"H": model.spec.horizon}
    return {
        "format": FORMAT, "kind": "dynamics", "source": source,
        "model": {"file": model_file, "format": fmt, "runtime": FORMATS[fmt].runtime,
                  **({"opset": OPSET} if fmt == "onnx" else {})},
        "inputs": [t.to_dict(sizes) for t in dynamics_inputs(model)], "outputs": [DELTA.to_dict(sizes)],
        "family": model.spec.family, "conditional": model.conditional, "horizon": model.spec.horizon,
        "step_s": model.spec.dt, "check": check,
    }


def readme(spec: dict[str, Any]) -> str:
    """``README.md`` of an export: how to use the model with nothing of s2s."""
    return _policy_readme(spec) if spec["kind"] == "policy" else _dynamics_readme(spec)


def _dynamics_readme(spec: dict[str, Any]) -> str:
    model, check, names = spec["model"], spec["check"], [t["name"] for t in spec["inputs"]]
    rows = "\n".join(f"| `{t['name']}` | {_shape(t)} {t['dtype']} | {', '.join(_fields(t))} | {t['doc']} |"
                     for t in [*spec["inputs"], *spec["outputs"]])
    return f"""# Exported dynamics model: {spec['source']}

`{model['file']}` ({model['format']}, runs with `{model['runtime']}`) is one step of the learned env
({spec['family']}, {spec['step_s']} s): the last {spec['horizon']} steps of history and the command about to be
held in, the change of the car's state over the next step out, in the body frame at the current step.
Its normalisation is inside. Batch dimension B is dynamic.

| tensor | shape | fields (units) | what |
|---|---|---|---|
{rows}

To roll out (as `conventions.apply_body_delta` and the learned env do): rotate `delta`'s (dx_b, dy_b) by the
car's yaw at t (before adding dyaw) into the world and add them to (x, y); add dyaw to the yaw and wrap it to
[-π, π); add (dvx, dvy, dyaw_rate) to the body velocities; append the row (delta, the new velocities, the
command just held) to the history and drop its oldest row. Start from {spec['horizon']} logged steps of history.

{_snippet(model["format"], model["file"], names, DYNAMICS_CALL)}

## Checked

On {check['observations']:,} windows of {check['checked_on']}, the largest difference from the model's own
deltas was {check['max_error']:.2e} (tolerance {check['tolerance']:g}).
"""


def _policy_readme(spec: dict[str, Any]) -> str:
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

{_snippet(model["format"], model["file"], names, POLICY_CALL)}

## Checked

On {check['observations']:,} observations ({check['recorded']:,} recorded in {check['checked_on']}, {check['sampled']:,}
sampled), the largest difference from the policy bundle's own actions was {check['max_error']:.2e}
(tolerance {check['tolerance']:g}).
"""


def _fields(tensor: dict[str, Any]) -> list[str]:
    fields = tensor["fields"]
    return [f"{n} ({u})" if u not in ("1", "-") else n for n, u in zip(fields["names"], fields["units"])]


def _shape(tensor: dict[str, Any]) -> str:
    return "[" + ", ".join(str(d) for d in tensor["shape"]) + "]"


def _snippet(fmt: str, file: str, names: list[str], call: str) -> str:
    """How to call the model from Python, for its format; ``call`` is the onnxruntime line (``{feeds}`` in it
    stands for the input dict)."""
    if fmt == "onnx":
        feeds = "{" + ", ".join(f'"{n}": {n}' for n in names) + "}"
        return f"""## Minimal use (Python, onnxruntime)

```python
import numpy as np, onnxruntime as ort
session = ort.InferenceSession("{file}")
# each input with a batch dimension, dtypes and shapes as in the table above
{call.format(feeds=feeds)}
```"""
    return f"""## Minimal use (Python, TorchScript; libtorch's `torch::jit::load` in C++ likewise)

```python
import torch
model = torch.jit.load("{file}")
# each input a tensor with a batch dimension, in this order — dtypes and shapes as in the table above
out = model({", ".join(names)})   # the first output (a policy with --gaussian: (action, loc, scale))
```"""
