"""``s2s import dataset``: someone's vehicle logs as a dynamics dataset, in the schema ``s2s collect`` writes.

Each log (CSV, Parquet or an MCAP topic of JSON messages) is read by the rules of
:mod:`s2s.core.data.importer` and the config (the *mapping*: which column is what, how pedals and steering
become τ and δ, the vehicle's constants, the surface). Published files::

    data.parquet      the rows, schema s2s.dynamics-dataset/1 (docs/datasets.md), maneuver = imported
    schema.json       the schema
    summary.json      hours per surface and layout, samples, episodes, coverage; ``sources``: each log's
                      path, sha256, size and the rows and episodes it gave

The dataset has no parent version: its lineage is its sources' digests (metadata ``sources``). Its config
holds ``vehicle``, ``rates`` and ``surface_types`` like a collected dataset's, so ``s2s distill`` (and a
deployment of a policy trained on it) reads them unchanged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from s2s.core import conventions as cv
from s2s.core import strict_json
from s2s.core.artifacts import DATASET, DatasetMeta
from s2s.core.config import Config, option
from s2s.core.data.dataset import SCHEMA_ID, schema_json, summarize, validate_table, write_parquet
from s2s.core.data.importer import CommandMapping, LogColumns, Resampling, import_log
from s2s.core.errors import ConfigError
from s2s.core.registry import Registry, Version
from s2s.core.registry.files import hash_file
from s2s.core.registry.refs import check_name
from s2s.core.sim import Rates, SurfaceTypes, VehicleParams


@dataclass(frozen=True)
class ImportConfig(Config):
    """The logs and how to read them (``--mapping FILE.toml`` is this config as TOML)."""

    sources: tuple[str, ...] = option((), "Log files: .csv, .parquet or .mcap (one topic of JSON messages).")
    topic: str = option("", "An MCAP log's topic; empty: its only JSON topic.")
    columns: LogColumns = option(default_factory=LogColumns, doc="Which column holds which quantity.")
    commands: CommandMapping = option(default_factory=CommandMapping, doc="Pedals and steering → τ, δ.")
    resampling: Resampling = option(default_factory=Resampling, doc="Episodes, and the surface driven on.")
    vehicle: VehicleParams = option(default_factory=VehicleParams, doc="The logged car's constants (mass, "
                                                                       "wheelbase, max_steer_rad, …).")
    rates: Rates = option(default_factory=Rates, doc="control_hz: the dataset's rate (the log is resampled to it).")
    surface_types: SurfaceTypes = option(default_factory=SurfaceTypes, doc="μ of each surface label (the mu column).")
    name: str = option("", "Dataset name; empty: imported-<first log's stem>.")

    def validate(self) -> None:
        self.check_with(name=lambda v: v and check_name(v))
        if not self.sources:
            raise ConfigError("s2s import dataset: name at least one log file")
        shortest = 2 * self.rates.control_dt
        if self.resampling.min_episode_s < shortest:
            raise ConfigError(f"resampling.min_episode_s = {self.resampling.min_episode_s:g}: an episode needs at "
                              f"least two steps ({shortest:g} s at {self.rates.control_hz} Hz)")
        if self.resampling.max_episode_s < self.resampling.min_episode_s:
            raise ConfigError(f"resampling.max_episode_s = {self.resampling.max_episode_s:g}: shorter than "
                              f"min_episode_s ({self.resampling.min_episode_s:g}), so every episode would be dropped")

    @property
    def dataset_name(self) -> str:
        return self.name or f"imported-{Path(self.sources[0]).stem.split('.')[0]}"


def run(cfg: ImportConfig, registry: Registry, show_progress: bool = True) -> Version:
    registry.check_publishable(cfg.dataset_name, "dataset")
    dt = cfg.rates.control_dt
    tables, sources, episode = [], [], 0
    for source in cfg.sources:  # every log is read and checked before anything is published
        path = Path(source)
        digest, size = hash_file(path) if path.is_file() else ("", 0)
        twice = next((s["path"] for s in sources if digest and s["sha256"] == digest), None)
        if twice is not None:
            raise ConfigError(f"log {path}: the same file as {twice}; its episodes would be on both sides of the "
                              "training / validation split")
        table = import_log(path, cfg.topic, cfg.columns, cfg.commands, cfg.resampling, cfg.vehicle,
                           cfg.surface_types, dt, episode)
        count = len(np.unique(table.column("episode").to_numpy()))
        sources.append({"path": str(path), "sha256": digest, "bytes": size, "rows": table.num_rows,
                        "episodes": count})
        tables.append(table)
        episode += count
    table = validate_table(pa.concat_tables(tables), cfg.dataset_name)
    with registry.publish(cfg.dataset_name, "dataset", config=cfg.to_dict()) as out:
        write_parquet(table, out.path / DATASET.data)
        summary = {**summarize(table, cfg.rates.control_hz), "sources": sources}
        (out.path / DATASET.schema).write_text(strict_json.dumps(schema_json()))
        (out.path / DATASET.summary).write_text(strict_json.dumps(summary))
        out.metrics.update(samples=summary["samples"], episodes=summary["episodes"], hours=summary["hours"])
        out.metadata.update(asdict(DatasetMeta(SCHEMA_ID, cfg.rates.control_hz, cfg.rates.physics_hz)),
                            state_layout=cv.STATE.as_dict(), action_layout=cv.ACTION.as_dict(),
                            sources=[{"path": s["path"], "sha256": s["sha256"]} for s in sources])
    assert out.version is not None
    return out.version
