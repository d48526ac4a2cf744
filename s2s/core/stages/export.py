"""``s2s export``: a policy's whole control step as an ONNX or TorchScript model that runs without s2s.

    s2s export --policy policy-trans-asphalt-full --format onnx
    s2s export --format torchscript --gaussian        # the newest policy; also output loc and scale

Published artifact (kind ``export``, default name ``export-<policy>-<format>``, parent: the policy)::

    model.onnx | model.torchscript.pt   state + reference in, command out (s2s.core.policy.step)
    spec.json                           inputs and outputs (shapes, fields, units, frames), control period,
                                        the car the commands are for, the check below (s2s.export/1)
    README.md                           how to drive with it from a car's state and a reference path

The export is loaded back by its own runtime (onnxruntime, ``torch.jit.load``) and run on observations —
rebuilt from a deployment of the policy on the PyBullet car where there is one, topped up with sampled
ones — against the bundle's own actions; above the tolerance nothing is published.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from torch import nn

from s2s.core import strict_json
from s2s.core.artifacts import DATASET, EXPORT, DynamicsMeta, ExportMeta, policy_traits
from s2s.core.config import Config, option
from s2s.core.errors import ConfigError
from s2s.core.export.check import Inputs, outputs, recorded, sampled, scaled_error
from s2s.core.export.dynamics import DynamicsStep, windows_inputs
from s2s.core.export.formats import FORMATS, ExportError, Loaded
from s2s.core.export.spec import dynamics_spec_json, readme, spec_json
from s2s.core.data.dataset import read_parquet
from s2s.core.dynamics.models import load_model
from s2s.core.policy.bundle import load_policy
from s2s.core.policy.step import Eager, PolicyStep
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import check_name
from s2s.core.runtime import seed_everything
from s2s.core.transfer.car import car_of, dataset_of


@dataclass(frozen=True)
class ExportConfig(Config):
    """Which policy (or dynamics model), to which format, checked on what."""

    policy: str = option("", "Policy ref; empty = the newest policy.")
    dynamics: str = option("", "A dynamics model ref to export instead of a policy (one step of the learned env).")
    format: str = option("onnx", "onnx (onnxruntime) or torchscript (torch.jit.load, libtorch).",
                         choices=tuple(FORMATS))
    gaussian: bool = option(False, "Also output the pre-tanh Gaussian's loc and scale (after the action).")
    check_on: str = option("", "What the check reads: a deployment of the policy (its recorded observations; empty "
                               "= its newest, if any), or for dynamics a dataset (empty = the model's own).")
    observations: int = option(10_000, "Inputs the check runs (a policy: recorded first, then sampled; dynamics: "
                                       "dataset windows, at most this many).", ge=1, le=1_000_000)
    tolerance: float = option(1e-5, "Largest difference from the original's outputs that passes (relative where "
                                    "an output exceeds 1 in size: a delta in metres).", gt=0, le=1)
    name: str = option("", "Artifact name; empty = export-<policy or model>-<format>.")
    seed: int = option(0, "Seed of the sampled observations and of the drawn dataset windows.", ge=0)
    threads: int = option(1, "Threads of the runtime in the check.", ge=1)

    def validate(self) -> None:
        self.check_with(name=lambda v: v and check_name(v))
        if self.dynamics and (self.policy or self.gaussian):
            raise ConfigError(f"dynamics = {self.dynamics!r} exports a dynamics model: leave out policy and gaussian")


@dataclass(frozen=True)
class _Subject:
    """What is exported: its version, the step module, the check's inputs, its spec (given the model file
    and the check) and the metadata the artifact copies from it."""

    version: Version
    step: nn.Module
    inputs: Inputs
    spec: Callable[[str, dict], dict]
    metadata: dict


def run(cfg: ExportConfig, registry: Registry, show_progress: bool = True) -> Version:
    seed_everything(cfg.seed)
    subject = _dynamics(cfg, registry) if cfg.dynamics else _policy(cfg, registry)
    source, step, inputs = subject.version, subject.step, subject.inputs
    name = registry.check_publishable(cfg.name or f"export-{source.name}-{cfg.format}", "export")
    with registry.publish(name, "export", config=cfg.to_dict(), parents=[source]) as out:
        model = out.path / EXPORT.model(cfg.format)
        FORMATS[cfg.format].write(step, model)
        own = outputs(Eager(step), inputs)
        loaded = Loaded(cfg.format, model, step.inputs, step.outputs[0], cfg.threads)
        error = scaled_error(outputs(loaded, inputs), own)
        if not error <= cfg.tolerance:
            raise ExportError(f"export of {source.ref} to {cfg.format}: its outputs differ from the original's by "
                              f"{error:.2e} (> tolerance {cfg.tolerance:g}) on {len(inputs)} inputs; nothing published")
        checked_on = inputs.recorded_in or "sampled"
        check = {"observations": len(inputs), "checked_on": checked_on, "recorded": inputs.recorded,
                 "sampled": inputs.sampled, "max_error": error, "tolerance": cfg.tolerance,
                 **_replayed(inputs, own)}
        spec = subject.spec(model.name, check)
        (out.path / EXPORT.spec).write_text(strict_json.dumps(spec))
        (out.path / EXPORT.readme).write_text(readme(spec))
        out.metrics.update(max_error=error, observations=len(inputs))
        out.metadata.update(asdict(ExportMeta(format=cfg.format, source=source.ref, checked_on=checked_on,
                                              recorded=inputs.recorded, sampled=inputs.sampled, max_error=error,
                                              exported=source.kind)), **subject.metadata)
    assert out.version is not None
    return out.version


def _policy(cfg: ExportConfig, registry: Registry) -> _Subject:
    version = registry.input(cfg.policy, "policy", "policy; run `s2s train` first or pass --policy")
    policy = load_policy(version.root, "cpu", version.ref)
    vehicle, _ = car_of(registry, registry.resolve(policy.info["dynamics"], kind="dynamics"))
    step = PolicyStep(policy, cfg.gaussian).eval()
    inputs = _check_inputs(cfg, registry, version, step, policy.dt)
    return _Subject(version, step, inputs,
                    lambda file, check: spec_json(step, cfg.format, file, version.ref, policy.dt, vehicle, check),
                    policy_traits(version))


def _dynamics(cfg: ExportConfig, registry: Registry) -> _Subject:
    version = registry.get(cfg.dynamics, kind="dynamics")
    model = load_model(version.root, "cpu")
    step = DynamicsStep(model).eval()
    found = dataset_of(registry, version)
    dataset = registry.get(cfg.check_on or found.ref, kind="dataset") if cfg.check_on or found else None
    feeds, count = windows_inputs(read_parquet(dataset.path(DATASET.data), dataset.ref), model, cfg.observations,
                                  cfg.seed) if dataset else ({}, 0)
    if not count:
        where = f"dataset {dataset.ref} is too short" if dataset else "the dataset it was distilled from is gone"
        raise ConfigError(f"dynamics {version.ref}: no windows to check the export on ({where}); pass check_on = "
                          "a dataset")
    meta = DynamicsMeta.of(version)
    return _Subject(version, step, Inputs(feeds, dataset.ref, count),
                    lambda file, check: dynamics_spec_json(step, cfg.format, file, version.ref, check),
                    {"family": meta.family, "conditional": meta.conditional})  # what a reader selects models on


def _check_inputs(cfg: ExportConfig, registry: Registry, policy: Version, step: PolicyStep, dt: float) -> Inputs:
    """The deployment's recorded observations (the named one, else the policy's newest), topped up with
    sampled ones to ``cfg.observations``."""
    deployment = _deployment(cfg, registry, policy)
    if deployment is None:
        return sampled(step, dt, cfg.observations, cfg.seed)
    rebuilt = recorded(deployment, step, dt, cfg.observations)
    missing = cfg.observations - len(rebuilt)
    return rebuilt.topped_up(sampled(step, dt, missing, cfg.seed)) if missing > 0 else rebuilt


def _replayed(inputs: Inputs, own: np.ndarray) -> dict[str, float]:
    """How closely the bundle, on the rebuilt observations, gives the commands the deployment applied (the
    trace and track round positions to the millimetre, so not exactly)."""
    if inputs.commands is None:
        return {}
    return {"recorded_commands_max_abs_error": float(np.abs(own[:inputs.recorded] - inputs.commands).max())}


def _deployment(cfg: ExportConfig, registry: Registry, policy: Version) -> Version | None:
    of_policy = lambda v: v.metadata.get("policy") == policy.ref and v.metadata.get("backend") == "pybullet"  # noqa: E731
    if not cfg.check_on:
        found = registry.newest("evaluation", of_policy)
        return registry.get(found.ref, kind="evaluation") if found else None
    deployment = registry.get(cfg.check_on, kind="evaluation")
    if not of_policy(deployment):
        raise ConfigError(f"check_on = {cfg.check_on!r} is not a deployment of {policy.ref} on the PyBullet car")
    return deployment
