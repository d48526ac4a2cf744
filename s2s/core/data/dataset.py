"""The dynamics dataset: one Parquet row per control step (10 Hz), its schema, checks and summary.

Row ``t`` of an episode holds the state at the *start* of control period ``t`` and the command held during
it, so ``(row t, row t+1)`` of one episode is one transition; windows never cross episodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from s2s.core import conventions as cv
from s2s.core.errors import S2SError

SCHEMA_ID = "s2s.dynamics-dataset/1"


class DataError(S2SError):
    """A dataset file that is missing, unreadable, or breaks the schema."""


@dataclass(frozen=True)
class Column:
    name: str
    type: pa.DataType
    unit: str
    doc: str


COLUMNS: tuple[Column, ...] = (
    Column("episode", pa.int32(), "-", "Episode id, unique within the dataset; windows never cross episodes."),
    Column("step", pa.int32(), "-", "Control step within the episode, from 0."),
    Column("t", pa.float64(), "s", "Time since the episode started."),
    Column("x", pa.float64(), "m", "CG position, world frame (east)."),
    Column("y", pa.float64(), "m", "CG position, world frame (north)."),
    Column("yaw", pa.float64(), "rad", "Heading, counter-clockwise from +x, wrapped to [-pi, pi)."),
    Column("vx", pa.float64(), "m/s", "Longitudinal velocity, body frame."),
    Column("vy", pa.float64(), "m/s", "Lateral velocity, body frame (left > 0)."),
    Column("yaw_rate", pa.float64(), "rad/s", "Yaw rate, body frame."),
    Column("tau", pa.float64(), "1", "Throttle (> 0) / brake (< 0) command held over the step, in [-1, 1]."),
    Column("delta", pa.float64(), "1", "Steering command held over the step, in [-1, 1] (> 0 left)."),
    Column("steer_rad", pa.float64(), "rad", "Mean road-wheel angle at the start of the step (rate-limited)."),
    Column("ax", pa.float64(), "m/s^2", "Body-frame longitudinal acceleration averaged over the step."),
    Column("ay", pa.float64(), "m/s^2", "Body-frame lateral acceleration averaged over the step."),
    Column("surface", pa.int8(), "-", "Surface label under the CG at the start of the step: 0 asphalt, 1 ice."),
    Column("mu", pa.float64(), "1", "Peak friction coefficient under the CG."),
    Column("layout", pa.string(), "-", "Surface layout the episode was driven on: asphalt, ice or mixed."),
    Column("maneuver", pa.string(), "-", "Maneuver the driver was performing."),
)
SCHEMA = pa.schema([pa.field(c.name, c.type, nullable=False) for c in COLUMNS], metadata={"s2s.schema": SCHEMA_ID})
FLOAT_COLUMNS = tuple(c.name for c in COLUMNS if pa.types.is_floating(c.type))


def schema_json() -> dict[str, Any]:
    """The schema as stored beside the Parquet file (``schema.json``) and documented in docs/datasets.md."""
    return {"id": SCHEMA_ID, "rate_hz": 10,
            "columns": [{"name": c.name, "type": str(c.type), "unit": c.unit, "doc": c.doc} for c in COLUMNS]}


class RowBuffer:
    """Column lists for rows appended one control step at a time."""

    def __init__(self) -> None:
        self.columns: dict[str, list[Any]] = {c.name: [] for c in COLUMNS}

    def __len__(self) -> int:
        return len(self.columns["episode"])

    def append(self, **row: Any) -> None:
        for name, values in self.columns.items():
            values.append(row[name])

    def to_table(self) -> pa.Table:
        return pa.Table.from_pydict(self.columns, schema=SCHEMA)


def write_parquet(table: pa.Table, path: Path) -> None:
    pq.write_table(table, path, compression="zstd", use_dictionary=["layout", "maneuver"], write_statistics=True)


def read_parquet(path: Path, source: str | None = None) -> pa.Table:
    """Read a dataset Parquet file and check it against the schema (one-line :class:`DataError` if not)."""
    name = source or str(path)
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise DataError(f"dataset {name}: {path.name} not found") from None
    except (OSError, pa.ArrowException) as err:
        raise DataError(f"dataset {name}: {path.name} is not a readable Parquet file ({err})") from None
    return validate_table(table, name)


def validate_table(table: pa.Table, source: str) -> pa.Table:
    """Columns present with the right types, no nulls, finite floats, actions in [-1, 1], surface ids known
    (conventions.SURFACES: a model's surface embedding has one row per id)."""
    missing = [c.name for c in COLUMNS if c.name not in table.column_names]
    if missing:
        raise DataError(f"dataset {source}: missing columns {', '.join(missing)}")
    for c in COLUMNS:
        actual = table.schema.field(c.name).type
        if pa.types.is_dictionary(actual):
            actual = actual.value_type
        if actual != c.type:
            raise DataError(f"dataset {source}: column {c.name} is {actual}, expected {c.type}")
        if table.column(c.name).null_count:
            raise DataError(f"dataset {source}: column {c.name} has {table.column(c.name).null_count} null values")
    for name in FLOAT_COLUMNS:
        values = table.column(name).to_numpy()
        bad = ~np.isfinite(values)
        if bad.any():
            raise DataError(f"dataset {source}: column {name} has {int(bad.sum())} NaN or infinite values "
                            f"(first at row {int(np.argmax(bad))})")
    for name in ("tau", "delta"):
        values = table.column(name).to_numpy()
        if values.size and (values.min() < -1 or values.max() > 1):
            raise DataError(f"dataset {source}: column {name} leaves [-1, 1]")
    surface = table.column("surface").to_numpy()
    if surface.size and (surface.min() < 0 or surface.max() >= len(cv.SURFACES)):
        raise DataError(f"dataset {source}: column surface holds ids outside 0–{len(cv.SURFACES) - 1} "
                        f"({', '.join(cv.SURFACES)})")
    table = table.select([c.name for c in COLUMNS])  # column order and extra columns do not matter
    return table.cast(SCHEMA) if table.schema != SCHEMA else table


HISTOGRAMS = {  # column → bin edges for the coverage report
    "vx": np.linspace(0, 70, 29),
    "tau": np.linspace(-1, 1, 21),
    "delta": np.linspace(-1, 1, 21),
    "ay": np.linspace(-12, 12, 25),
}


def summarize(table: pa.Table, control_hz: int) -> dict[str, Any]:
    """Hours per surface and layout, sample and episode counts, and coverage histograms per surface."""
    surface = table.column("surface").to_numpy()
    speed = np.hypot(table.column("vx").to_numpy(), table.column("vy").to_numpy())
    layout = np.asarray(table.column("layout").to_pylist(), dtype=object)
    coverage = {}
    for sid, name in enumerate(cv.SURFACES):
        mask = surface == sid
        coverage[name] = {
            col: {"edges": edges.round(3).tolist(),
                  "counts": np.histogram(np.clip(table.column(col).to_numpy()[mask], edges[0], edges[-1]),
                                         edges)[0].tolist()}
            for col, edges in HISTOGRAMS.items()
        }
    maneuvers = pc.value_counts(table.column("maneuver")).to_pylist()
    return {
        "samples": table.num_rows,
        "episodes": len(np.unique(table.column("episode").to_numpy())),
        "hours": {name: float((surface == sid).sum() / control_hz / 3600) for sid, name in enumerate(cv.SURFACES)},
        "hours_by_layout": {str(k): float((layout == k).sum() / control_hz / 3600) for k in sorted(set(layout))},
        "maneuvers": {m["values"]: m["counts"] for m in maneuvers},
        "speed_mps": {"mean": float(np.mean(speed)) if table.num_rows else 0.0,
                      "max": float(np.max(speed)) if table.num_rows else 0.0},
        "coverage": coverage,
    }
