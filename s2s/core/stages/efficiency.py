"""``s2s efficiency``: the learned env against the high-fidelity simulator on the same task, side by side.

    s2s efficiency                                   # the newest policy
    s2s efficiency --policy policy-trans-asphalt-full --worlds 1024

Paper §Training and Inference Efficiency: training in the distilled env is worth it only because it is
thousands of times faster than stepping the high-fidelity simulator. One process, one after the other on
the same machine, with the same policy choosing every action and the same observation code:

- **learned env**: the policy's own dynamics model and env rules, ``worlds × agents`` rows stepped as one
  batch on the training scenes (rollout SPS; finished rows reset as in training);
- **PyBullet**: one car on the deployment track at the dataset's control and physics rates, runs from
  seeded starts until ``pybullet_steps`` control steps (physics, track projection, observation, policy);
- **PPO end to end**: the SPS the policy's own training measured (collection + GAE + updates).

Published artifact (kind ``evaluation``, metadata ``measure = efficiency``, default name
``efficiency-<policy>``): ``efficiency.json`` with both measurements and the machine. Metrics:
``learned_sps``, ``pybullet_sps``, ``ppo_sps``, ``speedup`` (learned / PyBullet), ``ppo_speedup`` (PPO /
PyBullet), ``hours_150m_ppo`` / ``hours_150m_pybullet`` (150 M steps, the paper's budget, at those rates).
"""

from __future__ import annotations

import os
import platform
from dataclasses import asdict, dataclass

import numpy as np
import torch

from s2s.core import strict_json
from s2s.core.artifacts import EFFICIENCY, EfficiencyMeta, policy_traits
from s2s.core.config import Config, option
from s2s.core.dynamics.models import load_model
from s2s.core.policy.bundle import Policy, load_policy
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import check_name
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.env import EnvSettings
from s2s.core.rl.evaluate import rollout_throughput
from s2s.core.rl.surface import SurfaceSchedule
from s2s.core.runtime import check_device, resolve_device, seed_everything
from s2s.core.scenes.artifact import load_scene_artifact, scene_set
from s2s.core.sim import PyBulletCar, SurfaceMap
from s2s.core.track.io import load_track
from s2s.core.track.speed import SpeedProfileConfig, speed_profile
from s2s.core.transfer.car import car_of
from s2s.core.transfer.lap import LapLimits, PolicyController, StartPerturbation
from s2s.core.transfer.reference import LapReference
from s2s.core.transfer.throughput import lap_throughput

PAPER_BUDGET = 150_000_000  # env steps of the paper's PPO runs


@dataclass(frozen=True)
class EfficiencyConfig(Config):
    """Which policy, and how long each side is measured."""

    policy: str = option("", "Policy ref; empty = the newest policy.")
    worlds: int = option(256, "Learned env: worlds stepped as one batch (× the policy's agents per world).", ge=1)
    learned_steps: int = option(64, "Learned env: timed batched steps (after 4 untimed ones).", ge=1)
    pybullet_steps: int = option(600, "PyBullet: timed control steps (whole runs, so at least this many).", ge=1)
    track: str = option("putnam", "PyBullet: the track driven (a shipped name or a track file).")
    name: str = option("", "Artifact name; empty = efficiency-<policy>.")
    seed: int = option(0, "Seed of the start perturbations and the surface schedule.", ge=0)
    device: str = option("auto", "Where the learned env and its policy run: auto, cpu, cuda, cuda:N.")

    def validate(self) -> None:
        self.check_with(device=check_device, name=lambda v: v and check_name(v))


def run(cfg: EfficiencyConfig, registry: Registry, show_progress: bool = True) -> Version:
    seed_everything(cfg.seed)
    device = resolve_device(cfg.device)
    policy_version = registry.input(cfg.policy, "policy", "policy; run `s2s train` first or pass --policy")
    traits = policy_traits(policy_version)
    policy = load_policy(policy_version.root, "cpu", policy_version.ref)
    dynamics = registry.get(policy.info["dynamics"], kind="dynamics")
    name = registry.check_publishable(cfg.name or f"efficiency-{policy_version.name}", "evaluation")
    learned = _learned(cfg, registry, policy_version, dynamics, device)
    pybullet = _pybullet(cfg, registry, policy, dynamics)
    ppo_sps = float(policy_version.metrics.get("sps", float("nan")))
    metrics = {"learned_sps": learned["sps"], "pybullet_sps": pybullet["sps"], "ppo_sps": ppo_sps,
               "speedup": learned["sps"] / pybullet["sps"], "ppo_speedup": ppo_sps / pybullet["sps"],
               "hours_150m_ppo": PAPER_BUDGET / ppo_sps / 3600,
               "hours_150m_pybullet": PAPER_BUDGET / pybullet["sps"] / 3600,
               "learned_rows": learned["rows"]}
    with registry.publish(name, "evaluation", config=cfg.to_dict(), parents=[policy_version, dynamics],
                          metrics=metrics) as out:
        (out.path / EFFICIENCY.summary).write_text(strict_json.dumps({
            "policy": policy_version.ref, "dynamics": dynamics.ref, "learned": learned, "pybullet": pybullet,
            "ppo_sps": ppo_sps, "machine": _machine(device), "metrics": metrics}))
        out.metadata.update(asdict(EfficiencyMeta(measure="efficiency", backend="learned+pybullet",
                                                  policy=policy_version.ref, device=device.type)), **traits)
    assert out.version is not None
    return out.version


def _learned(cfg: EfficiencyConfig, registry: Registry, policy_version: Version, dynamics: Version,
             device: torch.device) -> dict:
    policy = load_policy(policy_version.root, device, policy_version.ref)
    bank = SceneBank.from_scenes(load_scene_artifact(scene_set(registry, "train")), device)
    settings = EnvSettings.of_policy(policy.info, source=f"policy {policy_version.ref}")
    schedule = SurfaceSchedule(policy.info.get("surface_schedule", "asphalt"))
    return rollout_throughput(policy.net, load_model(dynamics.root, device), bank,
                              settings.replace(worlds=cfg.worlds), policy.observation, schedule, device,
                              cfg.learned_steps)


def _pybullet(cfg: EfficiencyConfig, registry: Registry, policy: Policy, dynamics: Version) -> dict:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a deployment's single control thread, as in `s2s deploy`
    try:
        vehicle, rates = car_of(registry, dynamics)
        track = load_track(cfg.track)
        track = track.with_speed(track.v_ref if track.v_ref is not None else speed_profile(track, SpeedProfileConfig()))
        sim = PyBulletCar(vehicle, SurfaceMap(), rates)
        try:
            return lap_throughput(sim, PolicyController(policy, (vehicle.body_length_m, vehicle.body_width_m)),
                                  LapReference(track, track.v_ref), StartPerturbation(), LapLimits(),
                                  np.random.default_rng(cfg.seed), cfg.pybullet_steps)
        finally:
            sim.close()
    finally:
        torch.set_num_threads(threads)


def _machine(device: torch.device) -> dict:
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "torch": torch.__version__, "threads": torch.get_num_threads(),
            "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"}
