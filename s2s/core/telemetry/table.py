"""Someone else's time series as named columns in SI units: CSV, Parquet or MCAP, any sample rate.

A column name may carry its unit in parentheses (``time(s)``, ``vx(m/s)``, ``wheel_fl(kmph)``); the header
line of a CSV may start with ``#`` (``# time(s),x(m),…``). Values are converted to SI (s, m, m/s, rad) on
read; a unit that does not parse is an error naming the column. A Parquet timestamp or duration column is
read as seconds. Which column plays which role (:data:`ROLES`) is named by the caller (a flag, a mapping);
a role left unnamed is recognised by its common names, compared without units and case-insensitively.

An MCAP file is read from one topic of JSON-encoded messages (:mod:`s2s.core.telemetry.mcap_source`): each
message's numeric fields become columns named by their dotted path (``pose.position.x``), plus
``log_time(ns)``; a recognised name also matches a path's last part when only one path ends in it.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from s2s.core.errors import S2SError

# role → (the names it is recognised by, the kind of unit it holds: a key of UNITS, or None for a quantity
# kept in the column's own units, such as a pedal's % or a brake pressure)
ROLES: dict[str, tuple[tuple[str, ...], str | None]] = {
    "time": (("time", "t", "timestamp", "stamp", "time_s", "log_time"), "time"),
    "x": (("x", "x_m", "pos_x"), "length"),
    "y": (("y", "y_m", "pos_y"), "length"),
    "speed": (("speed", "v", "speed_mps"), "speed"),
    "vx": (("vx", "v_x"), "speed"),
    "vy": (("vy", "v_y"), "speed"),
    "yaw": (("yaw", "phi", "heading", "psi"), "angle"),
    "yaw_rate": (("yaw_rate", "omega", "r", "yawrate"), "angular rate"),
    "throttle": (("throttle", "throttle_cmd", "throttle_ped_cmd", "accel_pedal"), None),
    "brake": (("brake", "brake_cmd", "brake_ped_cmd", "brake_pressure"), None),
    "steering": (("steering", "delta", "steer", "steering_angle"), "angle"),
    "surface": (("surface",), None),
}
LAP_ROLES = ("time", "x", "y", "speed", "vx", "vy")
# What each unit is in SI, by kind.
UNITS = {"time": {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9},
         "length": {"m": 1.0, "km": 1e3, "mm": 1e-3, "cm": 1e-2, "ft": 0.3048},
         "speed": {"m/s": 1.0, "mps": 1.0, "km/h": 1 / 3.6, "kmph": 1 / 3.6, "kph": 1 / 3.6, "mph": 0.44704,
                   "ft/s": 0.3048},
         "angle": {"rad": 1.0, "deg": math.pi / 180},
         "angular rate": {"rad/s": 1.0, "deg/s": math.pi / 180}}
_NAME_AND_UNIT = re.compile(r"^\s*(?P<name>[^()]*?)\s*(?:\((?P<unit>[^()]*)\))?\s*$")


class TelemetryError(S2SError):
    """A telemetry file, or a column mapping, that cannot be read."""


@dataclass(frozen=True)
class ColumnMap:
    """Which source column plays each of :data:`LAP_ROLES` (``{"time": "timestamp", …}``, names as in the
    file, units included or not); roles left out are recognised by name."""

    columns: dict[str, str] = field(default_factory=dict)
    topic: str = ""  # an MCAP file's topic to read

    def __post_init__(self) -> None:
        unknown = sorted(set(self.columns) - set(LAP_ROLES))
        if unknown:
            raise TelemetryError(f"column mapping: unknown role(s) {', '.join(unknown)}; known: "
                                 f"{', '.join(LAP_ROLES)}")


@dataclass(frozen=True)
class Telemetry:
    """A drive: ``t [N]`` (s, from 0, strictly increasing), ``xy [N, 2]`` (m, a local metric frame) and
    ``speed [N]`` (m/s, ≥ 0), from ``source``."""

    source: str
    t: np.ndarray
    xy: np.ndarray
    speed: np.ndarray


def split_name(header: str) -> tuple[str, str | None]:
    """``"vx(m/s)"`` → ``("vx", "m/s")``; ``"x"`` → ``("x", None)``."""
    match = _NAME_AND_UNIT.match(header)
    if match is None:
        return header.strip(), None
    unit = match.group("unit")
    return match.group("name"), unit.strip() if unit is not None else None


def read_telemetry(path: Path, mapping: ColumnMap | None = None) -> Telemetry:
    """The drive in ``path`` (``.csv``, ``.parquet`` or ``.mcap``): time, position and speed in SI units.

    Speed is the ``speed`` column, else the norm of ``vx`` (and ``vy``), else derived from the positions."""
    path, mapping = Path(path), mapping or ColumnMap()
    values = resolve(read_columns(path, mapping.topic), mapping.columns, LAP_ROLES, ("time", "x", "y"), path,
                     lambda role: f"--column {role}=NAME")
    t = increasing_time(values["time"], path)
    xy = np.column_stack([values["x"], values["y"]])
    return Telemetry(str(path), t, xy, _speed(values, xy, t))


def read_columns(path: Path, topic: str = "") -> dict[str, np.ndarray]:
    """Every numeric column of a log file by its name as written: ``{name: [N]}``."""
    if not path.is_file():
        raise TelemetryError(f"telemetry {path}: no such file")
    suffix = path.suffix.lower()
    if topic and suffix != ".mcap":
        raise TelemetryError(f"telemetry {path}: --topic {topic} is for an MCAP file")
    if suffix == ".csv":
        return _read_csv(path)
    if suffix == ".parquet":
        return _read_parquet(path)
    if suffix == ".mcap":
        from s2s.core.telemetry.mcap_source import read_topic

        return read_topic(path, topic)
    raise TelemetryError(f"telemetry {path}: unknown format {suffix or '(none)'}; s2s reads .csv, .parquet and .mcap")


def resolve(columns: dict[str, np.ndarray], named: dict[str, str], roles: tuple[str, ...],
            required: tuple[str, ...], path: Path, hint: Callable[[str], str]) -> dict[str, np.ndarray]:
    """Role → values in SI (``[N]``) for each of ``roles`` the file has: the column ``named`` for it, else
    the one recognised by name. A named column the file lacks, a missing ``required`` role, a unit that
    does not parse or a value that is not a number are errors; ``hint(role)`` says how to name a column."""
    out = {}
    for role in roles:
        names, kind = ROLES[role]
        wanted = named.get(role, "")
        found = (wanted if wanted in columns else _by_name(columns, (wanted,), role, path, hint)) if wanted \
            else _by_name(columns, names, role, path, hint)
        if wanted and found is None:
            raise TelemetryError(f"telemetry {path}: {hint(role).replace('NAME', wanted)}: no such numeric column "
                                 f"(found: {', '.join(columns)})")
        if found is not None:
            out[role] = _to_si(columns[found], kind, found, path)
    missing = [role for role in required if role not in out]
    if missing:
        raise TelemetryError(f"telemetry {path}: no {missing[0]} column (found: {', '.join(columns) or 'none'}); "
                             f"name it with {hint(missing[0])}")
    return out


def increasing_time(time: np.ndarray, path: Path) -> np.ndarray:
    """``time [N]`` (s) from 0; refused unless it has 3 samples or more and strictly increases."""
    if len(time) < 3:
        raise TelemetryError(f"telemetry {path}: {len(time)} samples; need at least 3")
    step = np.diff(time)
    if not np.all(step > 0):
        bad = int(np.argmax(step <= 0)) + 1
        raise TelemetryError(f"telemetry {path}: time is not strictly increasing (sample {bad}: {time[bad]:g} s "
                             f"after {time[bad - 1]:g} s)")
    return time - time[0]


def _by_name(columns: dict[str, np.ndarray], names: tuple[str, ...], role: str, path: Path,
             hint: Callable[[str], str]) -> str | None:
    """The column whose name (unit aside, case-insensitive) is one of ``names``, in their order; else the one
    whose dotted path ends in it. Two paths ending in the same name are refused as ambiguous."""
    bare = {column: split_name(column)[0].lower() for column in columns}
    for name in (split_name(n)[0].lower() for n in names):
        exact = [column for column, b in bare.items() if b == name]
        if exact:
            return exact[0]
        tails = [column for column, b in bare.items() if b.rsplit(".", 1)[-1] == name]
        if len(tails) > 1:
            raise TelemetryError(f"telemetry {path}: several columns could be {role} ({', '.join(tails)}); name "
                                 f"one in full with {hint(role)}")
        if tails:
            return tails[0]
    return None


def _to_si(values: np.ndarray, kind: str | None, column: str, path: Path) -> np.ndarray:
    unit = split_name(column)[1]
    table = UNITS[kind] if kind else {}
    if kind and unit is not None and unit.lower() not in table:
        raise TelemetryError(f"telemetry {path}: column {column!r}: unit {unit!r} is not a {kind} unit "
                             f"({', '.join(table)})")
    if not np.all(np.isfinite(values)):
        bad = int(np.argmax(~np.isfinite(values)))
        raise TelemetryError(f"telemetry {path}: column {column!r} is not a number at sample {bad}")
    return values * (table[unit.lower()] if kind and unit is not None else 1.0)


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark is not part of the first name
    except (OSError, UnicodeDecodeError) as err:
        raise TelemetryError(f"telemetry {path}: cannot be read ({err})") from None
    lines = [(number, line) for number, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if not lines:
        raise TelemetryError(f"telemetry {path}: empty")
    header = [h.strip() for h in next(csv.reader([lines[0][1].lstrip("#")]))]
    if all(_is_number(h) for h in header):
        raise TelemetryError(f"telemetry {path}: the first line is data, not a header naming the columns")
    _unique(header, path)
    cells: list[list[float]] = []
    for number, line in lines[1:]:
        if line.lstrip().startswith("#"):
            continue
        row = next(csv.reader([line]))
        if len(row) != len(header):
            raise TelemetryError(f"telemetry {path}: line {number} has {len(row)} fields, the header {len(header)}")
        cells.append([_number(cell) for cell in row])
    data = np.array(cells, dtype=np.float64).reshape(len(cells), len(header))
    return {name: data[:, k] for k, name in enumerate(header)}


def _read_parquet(path: Path) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as err:  # pyarrow raises many types for a bad file; any of them means the same to a user
        raise TelemetryError(f"telemetry {path}: not a readable Parquet file ({type(err).__name__})") from None
    _unique(table.column_names, path)
    out = {}
    for name, column in zip(table.column_names, table.columns):
        if pa.types.is_timestamp(column.type) or pa.types.is_duration(column.type):
            ticks = pc.cast(column, pa.int64()).to_numpy(zero_copy_only=False).astype(np.float64)
            out[name] = ticks / {"s": 1, "ms": 1e3, "us": 1e6, "ns": 1e9}[column.type.unit]
            continue
        try:
            out[name] = np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)
        except (TypeError, ValueError, pa.ArrowException):
            continue  # a text column is no role's; it is skipped, and named if a mapping asks for it
    return out


def _unique(names: list[str], path: Path) -> None:
    seen = set()
    for name in names:
        if name in seen:
            raise TelemetryError(f"telemetry {path}: column {name!r} appears twice; which one is meant?")
        seen.add(name)


def _speed(values: dict[str, np.ndarray], xy: np.ndarray, t: np.ndarray) -> np.ndarray:
    if "speed" in values:
        return np.abs(values["speed"])
    if "vx" in values:
        return np.hypot(values["vx"], values.get("vy", np.zeros_like(values["vx"])))
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.diff(t)
    return np.concatenate([step[:1], 0.5 * (step[1:] + step[:-1]), step[-1:]])


def _is_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _number(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return math.nan  # text in a numeric file: reported by the role that reads it, ignored otherwise
