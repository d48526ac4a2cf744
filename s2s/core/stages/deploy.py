"""``s2s deploy``: zero-shot transfer of a policy bundle to the PyBullet car on a track.

    s2s deploy --track putnam --ice-patches 0 --runs 10          # the newest policy, nominal asphalt
    s2s deploy --policy policy-trans-c-mixed-full --track putnam --ice-patches 7
    s2s deploy --track my-track.csv --speed-scale 0.8
    s2s deploy --controller expert-privileged --track putnam --ice-patches 7   # the non-learned ceiling
    s2s deploy --track dev-circuit --sim learned                  # the same loop in the policy's own model

Published artifact (kind ``evaluation``, default name ``deploy-<policy or controller>-<track>-ice<N>``)::

    deployment.json   summary metrics (mean ± std over runs), per-run metrics, ice sites, what was deployed
    runs.parquet      one row per run: start, outcome, metrics
    trace.parquet     one row per control step of every run (docs/deploy.md)
    track.json        the track as driven, with its reference speed profile (s2s.track/1)
    deploy.mcap       physics-rate log of every run, the track and the ice patches (opens in Foxglove)
    paths.png         the track, the ice patches and the driven paths
    diagnostics.json  for each run that lost control: where the trouble began and ended, speed, grip, steering;
                      and the cross-track error by the track's curvature (inside offset, speed deficit)
    loss.png          speed, steering, grip and sideslip before each loss of control

The car is the one the policy's dynamics were distilled from (the dataset's vehicle config), at the
dataset's physics rate; the control period must be the policy's. An expert drives the car of the dataset
``--set dataset=REF`` (default: the newest dataset; the default car in a registry without one). ``--sim
learned`` steps the car with a dynamics model instead (the policy's own, or ``--set dynamics=REF``), as the
learned env does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyarrow.parquet as pq
import torch

from s2s.core import strict_json
from s2s.core.artifacts import DEPLOYMENT as FILES, EXPORT, DeploymentMeta, DynamicsMeta, ExportMeta, policy_traits
from s2s.core.config import Config, option
from s2s.core.errors import ConfigError
from s2s.core.export.formats import FORMATS, Loaded
from s2s.core.policy.bundle import load_policy
from s2s.core.progress import Progress
from s2s.core.registry import Registry, Version
from s2s.core.parallel import ordered_results
from s2s.core.registry.refs import check_name
from s2s.core.runtime import check_device, resolve_device, seed_everything
from s2s.core.sim import Rates, SurfaceMap, SurfaceTypes, VehicleParams
from s2s.core.track.ice import IcePatchConfig, IceSite, ice_sites
from s2s.core.track.io import load_track, save_track
from s2s.core.track.speed import PROFILES, SpeedProfileConfig, profile_name, speed_profile
from s2s.core.track.track import Track
from s2s.core.transfer.car import car_of, dataset_car
from s2s.core.transfer.diagnose import diagnose, plot_losses
from s2s.core.transfer.expert import EXPERTS, ExpertConfig, ExpertController
from s2s.core.transfer.ice import ice_surface_map
from s2s.core.transfer.lap import (
    Controller,
    LapLimits,
    LapResult,
    PolicyController,
    StartPerturbation,
    draw_start,
    lap_length,
)
from s2s.core.transfer.metrics import run_metrics, summarize
from s2s.core.transfer.offsets import tracking_by_curvature
from s2s.core.transfer.outputs import DeployLog, plot_paths, runs_table, trace_table
from s2s.core.transfer.reference import PROJECTION, WAYPOINT_CLOCKS, LapReference
from s2s.core.transfer.runs import CarSpec, RunJob, drive
from s2s.core.transfer.backends import LEARNED, PYBULLET, SIMULATORS

# 2 (2026-12-17): every run drives a fresh simulator (runs ≥ 1 no longer inherit the world of the run before),
# and the policy's step runs in one module (float32 throughout): earlier deployments are done again.
REVISION = 2
SPEED_SOURCES = ("auto", "computed", "track")
CONTROLLERS = ("policy", *EXPERTS)
RUNTIMES = ("torch", *FORMATS)
SHOWN_LOSSES = 10  # loss-of-control lines kept in the artifact's metadata (all are in diagnostics.json)


@dataclass(frozen=True)
class DeployConfig(Config):
    """Which policy, on which track, under which ice, how many runs."""

    RUN_ONLY: ClassVar[tuple[str, ...]] = (*Config.RUN_ONLY, "workers")

    policy: str = option("", "Policy ref; empty = the newest policy.")
    controller: str = option("policy", "What drives: the policy, or a non-learned ceiling — expert (pure "
                                       "pursuit + PI speed) or expert-privileged (also knows the grip ahead).",
                             choices=CONTROLLERS)
    dataset: str = option("", "An expert's car: the dataset whose vehicle it drives; empty = the newest "
                              "dataset (the default car without one).")
    expert: ExpertConfig = option(default_factory=ExpertConfig, doc="Gains of the expert controllers.")
    track: str = option("putnam", "A shipped track (putnam) or a track file (.json or .csv, docs/tracks.md).")
    ice_patches: int = option(0, "Ice patches on the lap (0 = nominal asphalt), placed by the rule in "
                                 "docs/deploy.md.", ge=0)
    runs: int = option(10, "Runs, each from a seeded start perturbation.", ge=1, le=1000)
    sim: str = option(PYBULLET, "What the car is: pybullet (the high-fidelity car), or learned — a dynamics "
                      "model stepping it as in the learned env, to tell the policy's own error from the transfer "
                      "gap.", choices=SIMULATORS)
    dynamics: str = option("", "With sim = learned: the dynamics model; empty = the policy's own.")
    waypoints: str = option(PROJECTION, "Where each step's waypoints start: projection — at the car's projection "
                            "on the centre-line; schedule — where the reference itself is at that time, as the "
                            "learned env's are its log's next steps (a car that falls behind sees them run ahead, "
                            "up to the lag at which its training called a car diverged; docs/deploy.md).",
                            choices=WAYPOINT_CLOCKS)
    speed_scale: float = option(1.0, "Multiplies the reference speed profile.", gt=0, le=2)
    reference: str = option("race-envelope", "The computed reference lap: race-envelope (the recorded race "
                                             "lap's envelope), grip-limit (half the grip, 35 m/s), or custom "
                                             "(the speed.… limits); docs/deploy.md.", choices=(*PROFILES, "custom"))
    speed_source: str = option("auto", "Reference speeds: computed from curvature, the track file's v_ref_mps "
                                       "column, or auto (the track's if it has one).", choices=SPEED_SOURCES)
    speed: SpeedProfileConfig = option(default_factory=SpeedProfileConfig, doc="Limits of the computed profile when "
                                                                                "reference = custom.")
    ice: IcePatchConfig = option(default_factory=IcePatchConfig, doc="Ice patch size and grip.")
    start: StartPerturbation = option(default_factory=StartPerturbation, doc="Seeded start perturbations.")
    limits: LapLimits = option(default_factory=LapLimits, doc="Loss-of-control criteria.")
    surface_types: SurfaceTypes = option(default_factory=SurfaceTypes, doc="Asphalt coefficients (the ice's μ is "
                                                                           "ice.mu).")
    log: bool = option(True, "Write the physics-rate MCAP log.")
    name: str = option("", "Evaluation name; empty = deploy-<policy>-<track>-ice<N>.")
    seed: int = option(0, "Seed of the start perturbations.", ge=0)
    threads: int = option(1, "Torch threads for the policy (1: a deployment's single control thread).", ge=1)
    workers: int = option(1, "Worker processes driving runs side by side, one car each; the deployment is the "
                             "same for any number.", ge=1, le=64)
    device: str = option("cpu", "Where the policy runs: cpu, cuda, cuda:N, auto.")
    runtime: str = option("torch", "What runs the policy: torch (its bundle), or its export run by onnxruntime "
                                   "(onnx) or torch.jit (torchscript); s2s export makes it.", choices=RUNTIMES)
    export: str = option("", "The export the runtime runs; empty = the policy's newest in that format.")

    def validate(self) -> None:
        self.check_with(device=check_device, name=lambda v: v and check_name(v))
        if self.reference != "custom" and self.speed != SpeedProfileConfig():
            raise ConfigError(f"reference = {self.reference!r} fixes the speed limits; set reference = custom "
                              "to use your own speed.… values")
        if self.controller != "policy" and self.policy:
            raise ConfigError(f"--controller {self.controller} drives without a policy: leave out --policy "
                              f"{self.policy}")
        if self.runtime != "torch" and (self.controller != "policy" or self.device != "cpu"):
            raise ConfigError(f"runtime = {self.runtime!r} runs an exported policy on the CPU: it needs controller "
                              "= policy and device = cpu")
        if self.export and self.runtime == "torch":
            raise ConfigError(f"export = {self.export!r} is run by runtime onnx or torchscript, not torch")
        if self.workers > 1 and self.device != "cpu":
            raise ConfigError(f"workers = {self.workers} drive on the CPU: set device = cpu or workers = 1")
        if self.dynamics and self.sim != LEARNED:
            raise ConfigError(f"dynamics = {self.dynamics!r} steps the car only with sim = {LEARNED}")
        if self.sim == LEARNED and (self.ice.mu != IcePatchConfig().mu or self.surface_types != SurfaceTypes()):
            raise ConfigError(f"sim = {LEARNED}: the model's ice is what it learned; ice.mu and surface_types "
                              "change only the PyBullet car")
        if self.controller == "policy" and self.dataset:
            raise ConfigError("dataset = … picks an expert's car; a policy drives the car its dynamics came from")

    @property
    def speed_limits(self) -> SpeedProfileConfig:
        """The limits of the computed reference lap."""
        return self.speed if self.reference == "custom" else PROFILES[self.reference]


def run(cfg: DeployConfig, registry: Registry, show_progress: bool = True) -> Version:
    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.threads)
    # 1. The track, its reference lap and its ice.
    track = load_track(cfg.track)
    reference_name = _reference_name(track, cfg)
    track = track.with_speed(_reference_speed(track, cfg))
    reference = LapReference(track, track.v_ref)
    sites = ice_sites(track, cfg.ice_patches, cfg.ice)
    surface = ice_surface_map(track, sites, cfg.ice, cfg.surface_types)
    # 2. Who drives, and the car it drives.
    driver = _driver(cfg, registry, reference, surface)
    model = _learned_model(cfg, registry, driver)
    car = CarSpec(driver.vehicle, surface, driver.rates, model.root if model else None)
    # 3. The runs, then what they showed.
    default_name = f"deploy-{driver.label}-{track.name}-ice{cfg.ice_patches}" + (f"-{LEARNED}" if model else "")
    name = registry.check_publishable(cfg.name or default_name, "evaluation")
    parents = driver.parents + ([model] if model and model not in driver.parents else [])
    with registry.publish(name, "evaluation", config=cfg.to_dict(), parents=parents) as out:
        log = DeployLog(out.path / FILES.log, {"controller": driver.ref, "track": track.name,
                                                  "ice_patches": str(cfg.ice_patches)}, track, surface) \
            if cfg.log else None
        results, runs, lengths = _drive_runs(cfg, driver, car, reference, log, show_progress)
        metrics = summarize(runs)
        pq.write_table(trace_table(results), out.path / FILES.trace, compression="zstd")
        pq.write_table(runs_table(runs), out.path / FILES.runs)
        save_track(track, out.path / FILES.track)
        plot_paths(track, sites, surface, results, f"{driver.ref} on {track.name}: {cfg.ice_patches} ice "
                   f"patches, {metrics['laps_completed']}/{cfg.runs} laps", out.path / FILES.figure)
        lines = _diagnose(results, runs, lengths, track, sites, cfg, driver, out.path)
        (out.path / FILES.summary).write_text(strict_json.dumps({
            "controller": cfg.controller, "policy": driver.policy, "dynamics": driver.dynamics, "track": track.name,
            "track_length_m": track.length, "reference_lap_s": reference.lap_time, "metrics": metrics,
            "runs": runs, "ice_sites": [site.__dict__ for site in sites], "vehicle": driver.vehicle.to_dict(),
            "rates": driver.rates.to_dict()}))
        out.metrics.update(metrics)
        out.metadata.update(asdict(DeploymentMeta(
            backend=cfg.sim, controller=cfg.controller, track=track.name, ice_patches=cfg.ice_patches,
            speed_scale=float(cfg.speed_scale), reference=reference_name, ice_mu=cfg.ice.mu, runtime=cfg.runtime,
            waypoints=cfg.waypoints, learned_model=model.ref if model else None)),
            losses=lines,
            **driver.metadata)
    assert out.version is not None
    return out.version


def _drive_runs(cfg: DeployConfig, driver: _Driver, car: CarSpec, reference: LapReference, log: DeployLog | None,
                show_progress: bool) -> tuple[list[LapResult], list[dict], list[float]]:
    """``cfg.runs`` runs from seeded starts (on ``cfg.workers`` processes): their results, their rows of
    ``runs.parquet``, and the distance each had to drive (m)."""
    rng = np.random.default_rng(cfg.seed)
    starts = [draw_start(reference, cfg.start, rng) for _ in range(cfg.runs)]
    jobs = [RunJob(driver.controller, car, reference, cfg.waypoints, cfg.limits, start, cfg.threads, log is not None)
            for start in starts]
    results, runs, lengths = [], [], []
    progress = Progress(f"deploy {driver.label} on {reference.track.name}", cfg.runs, "runs", show_progress)
    try:
        with progress.running():
            for k, driven in enumerate(ordered_results(drive, jobs, cfg.workers, progress.advance)):
                if log:
                    log.write_run(k, driven.steps, driven.result.outcome)
                start, result = starts[k], driven.result
                results.append(result)
                lengths.append(lap_length(reference.track, start))
                runs.append({"run": k, "outcome": result.outcome, "start_s_m": start.s, "start_d_m": start.d,
                             "start_heading_rad": start.heading, "start_speed_mps": start.speed,
                             **run_metrics(result, lengths[-1])})
                progress.advance(0, f"{int(sum(r['lap_completed'] for r in runs))} laps completed")
        if log:
            log.finish()
    except BaseException:
        if log:
            log.abandon()
        raise
    return results, runs, lengths


def _diagnose(results: list[LapResult], runs: list[dict], lengths: list[float], track: Track,
              sites: list[IceSite], cfg: DeployConfig, driver: _Driver, folder: Path) -> list[str]:
    """Write ``diagnostics.json`` and ``loss.png``; return the lines the artifact's metadata keeps."""
    losses = diagnose(results, [run["start_s_m"] for run in runs], lengths, track, sites, cfg.ice.zone_m)
    plot_losses(results, losses, f"{driver.ref} on {track.name}: where control was lost", folder / FILES.loss_figure)
    lines = [loss.line() for loss in losses]
    (folder / FILES.diagnostics).write_text(strict_json.dumps({
        "losses": [loss.to_dict() for loss in losses], "lines": lines,
        "tracking_by_curvature": [asdict(band) for band in tracking_by_curvature(results, track)]}))
    more = len(lines) - SHOWN_LOSSES
    return lines[:SHOWN_LOSSES] + ([f"… {more} more in {FILES.diagnostics}"] if more > 0 else [])


@dataclass(frozen=True)
class _Driver:
    """Who drives a deployment, on which car, and what its artifact records of it."""

    controller: Controller
    vehicle: VehicleParams
    rates: Rates
    label: str  # in the default artifact name
    ref: str  # in titles and logs
    parents: list[Version]
    metadata: dict[str, Any]
    policy: str | None = None
    dynamics: str | None = None


def _driver(cfg: DeployConfig, registry: Registry, reference: LapReference, surface: SurfaceMap) -> _Driver:
    if cfg.controller == "policy":
        return _policy_driver(cfg, registry)
    dataset = registry.get(cfg.dataset, kind="dataset") if cfg.dataset else registry.newest("dataset")
    vehicle, rates = dataset_car(dataset) if dataset else (VehicleParams(), Rates())
    privileged = cfg.controller == "expert-privileged"
    expert = ExpertController(reference, vehicle, rates.control_dt, cfg.expert, surface if privileged else None,
                              cfg.speed_limits)
    return _Driver(expert, vehicle, rates, cfg.controller, cfg.controller, [dataset] if dataset else [],
                   {"dataset": dataset.ref if dataset else None})


def _policy_driver(cfg: DeployConfig, registry: Registry) -> _Driver:
    version = registry.input(cfg.policy, "policy", "policy; run `s2s train` first or pass --policy")
    traits = policy_traits(version)
    policy = load_policy(version.root, resolve_device(cfg.device), version.ref)
    dynamics = registry.resolve(policy.info["dynamics"], kind="dynamics")
    vehicle, rates = car_of(registry, dynamics)
    if abs(rates.control_dt - policy.dt) > 1e-9:
        raise ConfigError(f"policy {version.ref}: control period {policy.dt} s, but the car runs at "
                          f"{rates.control_hz} Hz")
    controller = PolicyController(policy, (vehicle.body_length_m, vehicle.body_width_m),
                                  device=resolve_device(cfg.device))
    exported = _export(cfg, registry, version) if cfg.runtime != "torch" else None
    if exported is not None:
        controller.runtime = Loaded(cfg.runtime, exported.path(EXPORT.model(cfg.runtime)), controller.step.inputs,
                                    controller.step.outputs[0], cfg.threads)
    return _Driver(controller, vehicle, rates, version.name, version.ref,
                   [version, dynamics, *([exported] if exported else [])],
                   {"policy": version.ref, **traits, **({"export": exported.ref} if exported else {})},
                   version.ref, dynamics.ref)


def _export(cfg: DeployConfig, registry: Registry, policy: Version) -> Version:
    """The export of ``policy`` in the runtime's format: the named one (checked to be that), else the newest."""
    fits = lambda v: (v.metadata.get("source"), v.metadata.get("format")) == (policy.ref, cfg.runtime)  # noqa: E731
    version = registry.input(cfg.export, "export", f"{cfg.runtime} export of {policy.ref}; run `s2s export --policy "
                             f"{policy.ref} --format {cfg.runtime}` first", where=fits)
    meta = ExportMeta.of(version)
    if (meta.source, meta.format) != (policy.ref, cfg.runtime):
        raise ConfigError(f"export = {cfg.export!r} is a {meta.format} export of {meta.source}, not a {cfg.runtime} "
                          f"export of {policy.ref}")
    return version


def _learned_model(cfg: DeployConfig, registry: Registry, driver: _Driver) -> Version | None:
    """With sim = learned, the dynamics model that steps the car: ``cfg.dynamics``, else the policy's own."""
    if cfg.sim != LEARNED:
        return None
    if not (cfg.dynamics or driver.dynamics):
        raise ConfigError(f"sim = {LEARNED}: the {cfg.controller} controller has no dynamics model of its own; name "
                          "one with --set dynamics=REF")
    model = registry.input(cfg.dynamics or driver.dynamics, "dynamics", "dynamics model; run `s2s distill` first")
    if cfg.ice_patches and not DynamicsMeta.of(model).conditional:
        raise ConfigError(f"sim = {LEARNED} with {cfg.ice_patches} ice patches: {model.ref} is not surface-"
                          "conditioned, so it would drive the ice as asphalt")
    return model


def _reference_name(track: Track, cfg: DeployConfig) -> str:
    """What the report groups deployments by: the named profile (custom limits equal to a named profile
    count as it), or ``track`` for the file's own speeds."""
    from_track = cfg.speed_source == "track" or (cfg.speed_source == "auto" and track.v_ref is not None)
    if from_track and cfg.reference != DeployConfig.reference:
        raise ConfigError(f"track {track.name!r} has its own reference speeds (v_ref_mps), so reference = "
                          f"{cfg.reference!r} would not apply; set speed_source = computed to use it")
    return "track" if from_track else profile_name(cfg.speed_limits)


def _reference_speed(track: Track, cfg: DeployConfig) -> np.ndarray:
    """``[N]`` reference speeds (m/s) at the track's points, from ``cfg.speed_source``, scaled."""
    source = cfg.speed_source
    if source == "track" and track.v_ref is None:
        raise ConfigError(f"speed_source = 'track': track {track.name!r} has no v_ref_mps column")
    if source == "track" or (source == "auto" and track.v_ref is not None):
        return track.v_ref * cfg.speed_scale
    return speed_profile(track, cfg.speed_limits, cfg.speed_scale)
