"""``s2s deploy``: zero-shot transfer of a policy bundle to the PyBullet car on a track.

    s2s deploy --track putnam --ice-patches 0 --runs 10          # the newest policy, nominal asphalt
    s2s deploy --policy policy-trans-c-mixed-full --track putnam --ice-patches 7
    s2s deploy --track my-track.csv --speed-scale 0.8

Published artifact (kind ``evaluation``, default name ``deploy-<policy>-<track>-ice<N>``)::

    deployment.json   summary metrics (mean ± std over runs), per-run metrics, ice sites, what was deployed
    runs.parquet      one row per run: start, outcome, metrics
    trace.parquet     one row per control step of every run (docs/deploy.md)
    track.json        the track as driven, with its reference speed profile (s2s.track/1)
    deploy.mcap       physics-rate log of every run, the track and the ice patches (opens in Foxglove)
    paths.png         the track, the ice patches and the driven paths

The car is the one the policy's dynamics were distilled from (the dataset's vehicle config), at the
dataset's physics rate; the control period must be the policy's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from s2s.core.config import Config, option
from s2s.core.errors import ConfigError
from s2s.core.policy.bundle import load_policy, policy_traits
from s2s.core.progress import Progress
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import check_name
from s2s.core.runtime import check_device, resolve_device, seed_everything
from s2s.core.sim import PyBulletCar, SurfaceTypes
from s2s.core.track.ice import IcePatchConfig, ice_sites
from s2s.core.track.io import load_track, save_track
from s2s.core.track.speed import SpeedProfileConfig, speed_profile
from s2s.core.track.track import Track
from s2s.core.transfer.car import car_of
from s2s.core.transfer.ice import ice_surface_map
from s2s.core.transfer.lap import LapLimits, StartPerturbation, draw_start, lap_length, run_lap
from s2s.core.transfer.metrics import run_metrics, summarize
from s2s.core.transfer.outputs import DeployLog, plot_paths, trace_table
from s2s.core.transfer.reference import LapReference

SPEED_SOURCES = ("auto", "computed", "track")
FILES = {"summary": "deployment.json", "runs": "runs.parquet", "trace": "trace.parquet", "track": "track.json",
         "log": "deploy.mcap", "figure": "paths.png"}


@dataclass(frozen=True)
class DeployConfig(Config):
    """Which policy, on which track, under which ice, how many runs."""

    policy: str = option("", "Policy ref; empty = the newest policy.")
    track: str = option("putnam", "A shipped track (putnam) or a track file (.json or .csv, docs/tracks.md).")
    ice_patches: int = option(0, "Ice patches on the lap (0 = nominal asphalt), placed by the rule in "
                                 "docs/deploy.md.", ge=0)
    runs: int = option(10, "Runs, each from a seeded start perturbation.", ge=1, le=1000)
    speed_scale: float = option(1.0, "Multiplies the reference speed profile.", gt=0, le=2)
    speed_source: str = option("auto", "Reference speeds: computed from curvature, the track file's v_ref_mps "
                                       "column, or auto (the track's if it has one).", choices=SPEED_SOURCES)
    speed: SpeedProfileConfig = option(default_factory=SpeedProfileConfig, doc="The computed speed profile.")
    ice: IcePatchConfig = option(default_factory=IcePatchConfig, doc="Ice patch size and grip.")
    start: StartPerturbation = option(default_factory=StartPerturbation, doc="Seeded start perturbations.")
    limits: LapLimits = option(default_factory=LapLimits, doc="Loss-of-control criteria.")
    surface_types: SurfaceTypes = option(default_factory=SurfaceTypes, doc="Asphalt coefficients (the ice's μ is "
                                                                           "ice.mu).")
    log: bool = option(True, "Write the physics-rate MCAP log.")
    name: str = option("", "Evaluation name; empty = deploy-<policy>-<track>-ice<N>.")
    seed: int = option(0, "Seed of the start perturbations.", ge=0)
    threads: int = option(1, "Torch threads for the policy (1: a deployment's single control thread).", ge=1)
    device: str = option("cpu", "Where the policy runs: cpu, cuda, cuda:N, auto.")

    def validate(self) -> None:
        self.check_with(device=check_device, name=lambda v: v and check_name(v))


def run(cfg: DeployConfig, registry: Registry, show_progress: bool = True) -> Version:
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.threads)
    # 1. The policy, and the car its dynamics were distilled from.
    policy_version = registry.input(cfg.policy, "policy", "policy; run `s2s train` first or pass --policy")
    policy = load_policy(policy_version.root, resolve_device(cfg.device), policy_version.ref)
    dynamics = registry.resolve(policy.info["dynamics"], kind="dynamics")
    vehicle, rates = car_of(registry, dynamics)
    if abs(rates.control_dt - policy.dt) > 1e-9:
        raise ConfigError(f"policy {policy_version.ref}: control period {policy.dt} s, but the car runs at "
                          f"{rates.control_hz} Hz")
    # 2. The track, its reference lap and its ice.
    track = load_track(cfg.track)
    track = track.with_speed(_reference_speed(track, cfg))
    reference = LapReference(track, track.v_ref)
    sites = ice_sites(track, cfg.ice_patches, cfg.ice)
    surface = ice_surface_map(track, sites, cfg.ice, cfg.surface_types)
    # 3. The runs.
    name = cfg.name or f"deploy-{policy_version.name}-{track.name}-ice{cfg.ice_patches}"
    check_name(name)
    rng = np.random.default_rng(cfg.seed)
    with registry.publish(name, "evaluation", config=cfg.to_dict(), parents=[policy_version, dynamics]) as out:
        log = DeployLog(out.path / FILES["log"], {"policy": policy_version.ref, "track": track.name,
                                                  "ice_patches": str(cfg.ice_patches)}, track, surface) \
            if cfg.log else None
        sim = PyBulletCar(vehicle, surface, rates)
        results, runs = [], []
        progress = Progress(f"deploy {policy_version.name} on {track.name}", cfg.runs, "runs", show_progress)
        try:
            with progress.running():
                for k in range(cfg.runs):
                    start = draw_start(reference, cfg.start, rng)
                    if log:
                        log.begin_run(k)
                    result = run_lap(sim, policy, reference, start, cfg.limits, log.step if log else None)
                    if log:
                        log.end_run(result.outcome)
                    results.append(result)
                    runs.append({"run": k, "outcome": result.outcome, "start_s_m": start.s, "start_d_m": start.d,
                                 "start_heading_rad": start.heading, "start_speed_mps": start.speed,
                                 **run_metrics(result, lap_length(track, start))})
                    progress.advance(1, f"{int(sum(r['lap_completed'] for r in runs))} laps completed")
            if log:
                log.finish()
        except BaseException:
            if log:
                log.abandon()
            raise
        finally:
            sim.close()
        metrics = summarize(runs)
        pq.write_table(trace_table(results), out.path / FILES["trace"], compression="zstd")
        pq.write_table(pa.Table.from_pylist(runs), out.path / FILES["runs"])
        save_track(track, out.path / FILES["track"])
        plot_paths(track, sites, surface, results, f"{policy_version.ref} on {track.name}: {cfg.ice_patches} ice "
                   f"patches, {metrics['laps_completed']}/{cfg.runs} laps", out.path / FILES["figure"])
        (out.path / FILES["summary"]).write_text(json.dumps({
            "policy": policy_version.ref, "dynamics": dynamics.ref, "track": track.name,
            "track_length_m": track.length, "reference_lap_s": reference.lap_time, "metrics": metrics,
            "runs": runs, "ice_sites": [site.__dict__ for site in sites], "vehicle": vehicle.to_dict(),
            "rates": rates.to_dict()}, indent=1, default=float) + "\n")
        out.metrics.update(metrics)
        out.metadata.update(backend="pybullet", policy=policy_version.ref, track=track.name,
                            ice_patches=cfg.ice_patches, speed_scale=cfg.speed_scale,
**policy_traits(policy_version.metadata))
    assert out.version is not None
    return out.version


def _reference_speed(track: Track, cfg: DeployConfig) -> np.ndarray:
    """``[N]`` reference speeds (m/s) at the track's points, from ``cfg.speed_source``, scaled."""
    source = cfg.speed_source
    if source == "track" and track.v_ref is None:
        raise ConfigError(f"speed_source = 'track': track {track.name!r} has no v_ref_mps column")
    if source == "track" or (source == "auto" and track.v_ref is not None):
        return track.v_ref * cfg.speed_scale
    return speed_profile(track, cfg.speed, cfg.speed_scale)
