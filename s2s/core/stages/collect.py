"""``s2s collect``: drive the high-fidelity car and publish a dynamics dataset.

    s2s collect --sim pybullet --surface mixed --duration 10m --seed 1
    s2s collect --surface asphalt --surface mixed --duration 4h --workers 2   # the paper's 8 h dataset
    s2s collect --surface mixed --policy policy-ddm-re-c-mixed-full --duration 1h   # the policy's own states
    s2s collect --surface asphalt --duration 4h --workers 8 --executor ray --ray-address auto   # on a cluster

With ``--policy``, a share of each layout's time (``policy_driver.share``) is driven by that policy on
generated road courses laid across the arena (:mod:`s2s.core.driving.policy_driver`), the rest by the
scripted driver; the dataset's parent is the policy.

With ``--executor ray`` each worker's slice is a Ray task (:mod:`s2s.core.cluster`) instead of a local
process: the same slices, seeded the same way, so the dataset is the same (same digest) for the same seed
and worker count. Where the slices run is not part of the dataset's config.

Published artifact (kind ``dataset``, default name ``pybullet-<layouts>``, e.g. ``pybullet-asphalt-mixed``,
or ``pybullet-<layouts>-<policy name>`` with a policy)::

    data.parquet      10 Hz rows, schema in schema.json and docs/datasets.md
    schema.json       column names, types, units
    summary.json      hours per surface and layout, samples, episodes, coverage histograms per surface
    surfaces.json     the surface map of each layout (patch polygons, μ and tyre coefficients)
    raw/<layout>-<k>.mcap   physics-rate logs, one per task (Foxglove-readable)
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from s2s.core.artifacts import DATASET, DatasetMeta
from s2s.core import strict_json
from s2s.core import conventions as cv
from s2s.core.config import Config, option
from s2s.core.data.dataset import SCHEMA, SCHEMA_ID, schema_json, summarize, write_parquet
from s2s.core.data.recording import (POLICY, SCRIPTED, PolicySource, RecordingSpec, RecordingTask, layout_surface,
                                     record)
from s2s.core.driving.arena import LAYOUTS, MixedLayoutConfig
from s2s.core.driving.policy_driver import MIN_ARENA_M, PolicyDriverConfig
from s2s.core.driving.session import DriverConfig
from s2s.core.errors import ConfigError, Interrupted, RegistryError
from s2s.core.parallel import LOCAL, check_executor, run_tasks
from s2s.core.policy.bundle import load_policy
from s2s.core.progress import Progress
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import check_name
from s2s.core.sim import Rates, SurfaceTypes, VehicleParams

DURATION_RE = re.compile(r"^\s*([0-9]+(?:\.[0-9]+)?)\s*(s|m|h)?\s*$")
UNIT_S = {"s": 1, "m": 60, "h": 3600, None: 1}


@dataclass(frozen=True)
class CollectConfig(Config):
    """What to drive, for how long, and how."""

    sim: str = option("pybullet", "High-fidelity simulator.", choices=("pybullet",))
    surfaces: tuple[str, ...] = option(("mixed",), "Surface layouts to drive, each for `duration`: "
                                                   "asphalt, ice, mixed (asphalt with ice patches).")
    duration: str = option("10m", "Driving time per layout: seconds, or with a unit (90s, 10m, 4h).")
    workers: int = option(1, "Worker processes, one simulator each. Same seed and workers give the same data.",
                          ge=1, le=64)
    seed: int = option(0, "Seed of the driver, the maneuvers and the ice layout.", ge=0)
    name: str = option("", "Dataset name; empty means pybullet-<layouts> (e.g. pybullet-mixed).")
    raw_log: bool = option(True, "Write the physics-rate MCAP logs.")
    viz_hz: int = option(50, "Rate of the Foxglove pose and transform topics in the logs, Hz.", ge=1)
    rates: Rates = option(default_factory=Rates, doc="Physics and control rates.")
    vehicle: VehicleParams = option(default_factory=VehicleParams, doc="The car.")
    surface_types: SurfaceTypes = option(default_factory=SurfaceTypes, doc="Tyre-road coefficients per surface.")
    mixed: MixedLayoutConfig = option(default_factory=MixedLayoutConfig, doc="Ice patches of the mixed layout.")
    driver: DriverConfig = option(default_factory=DriverConfig, doc="The data-collection driver.")
    policy: str = option("", "Policy ref: it drives policy_driver.share of the time on generated road courses "
                             "(data from the states it visits, for re-distillation); empty = the scripted "
                             "driver only.")
    policy_driver: PolicyDriverConfig = option(default_factory=PolicyDriverConfig, doc="How the policy drives.")

    def validate(self) -> None:
        unknown = [s for s in self.surfaces if s not in LAYOUTS]
        if not self.surfaces or unknown or len(set(self.surfaces)) != len(self.surfaces):
            raise ConfigError(f"CollectConfig.surfaces = {list(self.surfaces)}: give distinct layouts from "
                              f"{', '.join(LAYOUTS)}")
        if self.steps_per_layout < 1:
            raise ConfigError(f"CollectConfig.duration = {self.duration!r}: shorter than one control step")
        if self.name:
            try:
                check_name(self.name)
            except RegistryError as err:
                raise ConfigError(f"CollectConfig.name: {err}") from None
        if self.policy and self.driver.supervisor.arena_m < MIN_ARENA_M:
            raise ConfigError(f"CollectConfig.driver.supervisor.arena_m = {self.driver.supervisor.arena_m:g}: a "
                              f"policy's road courses need an arena of at least {MIN_ARENA_M:g} m")
        if self.rates.physics_hz % self.viz_hz:
            raise ConfigError(f"CollectConfig.viz_hz = {self.viz_hz}: must divide physics_hz ({self.rates.physics_hz})")

    @property
    def duration_s(self) -> float:
        match = DURATION_RE.match(self.duration)
        if not match:
            raise ConfigError(f"CollectConfig.duration = {self.duration!r}: expected a number of seconds or "
                              "a number with s, m or h (90s, 10m, 4h)")
        return float(match.group(1)) * UNIT_S[match.group(2)]

    @property
    def steps_per_layout(self) -> int:
        return round(self.duration_s * self.rates.control_hz)

    def dataset_name(self, policy: Version | None = None) -> str:
        """The name to publish under, given the policy that drives (if any)."""
        return self.name or "-".join([self.sim, *self.surfaces] + ([policy.name] if policy else []))


def run(cfg: CollectConfig, registry: Registry, show_progress: bool = True, executor: str = LOCAL,
        ray_address: str = "") -> Version:
    """Drive, record and publish; the slices run as local processes or, with ``executor = ray``, as Ray tasks
    on the cluster at ``ray_address`` (empty: a local Ray instance)."""
    check_executor(executor, ray_address)
    policy = registry.get(cfg.policy, kind="policy") if cfg.policy else None
    registry.check_publishable(cfg.dataset_name(policy), "dataset")
    spec = RecordingSpec(cfg.seed, cfg.vehicle, cfg.rates, cfg.surface_types, cfg.mixed, cfg.driver, cfg.viz_hz,
                         _policy_source(policy, cfg) if policy else None)
    with registry.publish(cfg.dataset_name(policy), "dataset", config=cfg.to_dict(),
                          parents=[policy] if policy else []) as out:
        # 1. Plan: each layout's steps split into one slice per worker, each slice seeded on its own. The
        # logs are written outside the staging folder, so that an interrupted run leaves them behind.
        run_key = f"collect-{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}"
        raw = registry.run_folder(run_key) / DATASET.raw
        raw.mkdir()
        tasks = _plan(cfg, raw, policy is not None)
        # 2. Drive every slice (in worker processes when workers > 1, or as Ray tasks).
        progress = Progress("collect", cfg.duration_s * len(cfg.surfaces), "sim-s", enabled=show_progress)
        try:
            with progress.running():
                tables = run_tasks(_record, [(t, spec) for t in tasks], cfg.workers, progress.advance, executor,
                                   ray_address)
        except KeyboardInterrupt:
            raise Interrupted(f"collect stopped by a signal: no dataset published; the logs recorded so far are "
                              f"in {raw} (finished MCAP files; a killed run leaves .partial ones for `s2s logs "
                              f"recover`)") from None
        except BaseException:
            registry.finish_run(run_key)  # a failed run leaves nothing behind
            raise
        os.replace(raw, out.path / DATASET.raw)
        registry.finish_run(run_key)
        # 3. One table with dataset-wide episode ids, then the files beside it.
        table, offsets = _merge(tables)
        write_parquet(table, out.path / DATASET.data)
        summary = summarize(table, cfg.rates.control_hz)
        summary["tasks"] = [{"layout": t.layout, "slice": t.chunk, "driver": t.driver, "steps": t.steps,
                             "first_episode": first,
                             "log": f"{DATASET.raw}/{Path(t.log_path).name}" if t.log_path else None}
                            for t, first in zip(tasks, offsets)]
        _write_json(out.path / DATASET.schema, schema_json())
        _write_json(out.path / DATASET.summary, summary)
        _write_json(out.path / DATASET.surfaces, {layout: layout_surface(spec, layout).to_json()
                                                 for layout in cfg.surfaces})
        out.metrics.update(samples=summary["samples"], episodes=summary["episodes"], hours=summary["hours"],
                           sim_seconds_per_second=round(progress.rate(), 1))
        out.metadata.update(asdict(DatasetMeta(SCHEMA_ID, cfg.rates.control_hz, cfg.rates.physics_hz)),
                            state_layout=cv.STATE.as_dict(), action_layout=cv.ACTION.as_dict())
    assert out.version is not None
    return out.version


def _policy_source(policy: Version, cfg: CollectConfig) -> PolicySource:
    """The policy for the workers; refused here when its control period is not the car's."""
    dt = load_policy(policy.root, "cpu", policy.ref).dt
    if abs(dt - cfg.rates.control_dt) > 1e-9:
        raise ConfigError(f"policy {policy.ref}: control period {dt} s, but collect drives at "
                          f"{cfg.rates.control_hz} Hz")
    return PolicySource(str(policy.root), policy.ref, cfg.policy_driver)


def _plan(cfg: CollectConfig, raw: Path, with_policy: bool) -> list[RecordingTask]:
    """Each layout's steps: the policy's share (with a policy) and the scripted driver's rest, each split
    into one slice per worker."""
    tasks = []
    for layout in cfg.surfaces:
        policy_steps = round(cfg.steps_per_layout * cfg.policy_driver.share) if with_policy else 0
        for driver, total in ((SCRIPTED, cfg.steps_per_layout - policy_steps), (POLICY, policy_steps)):
            base, extra = divmod(total, cfg.workers)
            for chunk in range(cfg.workers):
                steps = base + (1 if chunk < extra else 0)
                if steps:
                    stem = layout if driver == SCRIPTED else f"{layout}-{POLICY}"
                    log = str(raw / f"{stem}-{chunk}.mcap") if cfg.raw_log else None
                    tasks.append(RecordingTask(layout, chunk, steps, log, driver))
    return tasks


def _record(job: tuple[RecordingTask, RecordingSpec]) -> pa.Table:
    return record(*job)


def _merge(tables: list[pa.Table]) -> tuple[pa.Table, list[int]]:
    """Concatenate task tables in task order, renumbering episodes so ids are unique and ascending.

    Returns the table and each task's first episode id (its logs use task-local ids from 0).
    """
    shifted, offsets, offset = [], [], 0
    index = SCHEMA.get_field_index("episode")
    for table in tables:
        episodes = table.column("episode")
        offsets.append(offset)
        shifted.append(table.set_column(index, SCHEMA.field("episode"),
                                        pc.add(episodes, pa.scalar(offset, pa.int32()))))
        offset += (pc.max(episodes).as_py() + 1) if table.num_rows else 0
    return pa.concat_tables(shifted).cast(SCHEMA), offsets


def _write_json(path: Path, data: object) -> None:
    path.write_text(strict_json.dumps(data, sort_keys=True))
