"""Someone else's time series as named columns in SI units: CSV, Parquet or MCAP, any sample rate.

A column name may carry its unit in parentheses (``time(s)``, ``vx(m/s)``, ``wheel_fl(kmph)``); the header
line of a CSV may start with ``#`` (``# time(s),x(m),…``). Values are converted to SI (s, m, m/s, rad) on
read; a unit that does not parse is an error naming the column. A :class:`ColumnMap` says which column
plays which role (``time``, ``x``, ``y``, ``speed``, ``vx``, ``vy``); without one, common names are
recognised (``time``/``t``/``timestamp``, ``x``, ``y``, ``speed``/``v``, ``vx``, ``vy``).

An MCAP file is read from one topic of JSON-encoded messages (``ColumnMap.topic``; by default the only
JSON topic, or s2s's own ``/vehicle/state``): each message's numeric fields become columns named by their
dotted path (``pose.position.x``), plus ``log_time(ns)``; a default name also matches a path's last part
when only one path ends in it.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from s2s.core.errors import S2SError

ROLES = ("time", "x", "y", "speed", "vx", "vy")
# Names recognised for a role when no mapping names its column (compared without units, case-insensitive).
DEFAULT_NAMES = {"time": ("time", "t", "timestamp", "stamp", "time_s", "log_time"), "x": ("x", "x_m", "pos_x"),
                 "y": ("y", "y_m", "pos_y"), "speed": ("speed", "v", "speed_mps"), "vx": ("vx", "v_x"),
                 "vy": ("vy", "v_y")}
# What each unit is in SI, by the kind of quantity a role holds.
UNITS = {"time": {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9},
         "length": {"m": 1.0, "km": 1e3, "mm": 1e-3, "cm": 1e-2, "ft": 0.3048},
         "speed": {"m/s": 1.0, "mps": 1.0, "km/h": 1 / 3.6, "kmph": 1 / 3.6, "kph": 1 / 3.6, "mph": 0.44704,
                   "ft/s": 0.3048},
         "angle": {"rad": 1.0, "deg": math.pi / 180},
         "angular rate": {"rad/s": 1.0, "deg/s": math.pi / 180}}
KIND = {"time": "time", "x": "length", "y": "length", "speed": "speed", "vx": "speed", "vy": "speed"}
_NAME_AND_UNIT = re.compile(r"^\s*(?P<name>[^()]*?)\s*(?:\((?P<unit>[^()]*)\))?\s*$")


class TelemetryError(S2SError):
    """A telemetry file, or a column mapping, that cannot be read."""


@dataclass(frozen=True)
class ColumnMap:
    """Which source column plays each role (``{"time": "timestamp", …}``, names as in the file, units
    included or not); roles left out are looked up by :data:`DEFAULT_NAMES`."""

    columns: dict[str, str] = field(default_factory=dict)
    topic: str = ""  # an MCAP file's topic to read

    def __post_init__(self) -> None:
        unknown = sorted(set(self.columns) - set(ROLES))
        if unknown:
            raise TelemetryError(f"column mapping: unknown role(s) {', '.join(unknown)}; known: {', '.join(ROLES)}")


@dataclass(frozen=True)
class Telemetry:
    """A drive: ``t [N]`` (s, strictly increasing), ``xy [N, 2]`` (m, a local metric frame) and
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
    """The drive in ``path`` (``.csv`` or ``.parquet``): time, position and speed in SI units.

    Speed is the ``speed`` column, else the norm of ``vx`` (and ``vy``), else derived from the positions."""
    path, mapping = Path(path), mapping or ColumnMap()
    columns = read_columns(path, mapping.topic)
    roles = _resolve(columns, mapping, path)
    values = {role: to_si(columns[name], KIND[role], name, path) for role, name in roles.items()}
    for role in ("time", "x", "y"):
        if role not in values:
            raise TelemetryError(f"telemetry {path}: no {role} column (found: {', '.join(columns)}); name it with "
                                 f"--column {role}=NAME")
    t = values["time"]
    if len(t) < 3:
        raise TelemetryError(f"telemetry {path}: {len(t)} samples; need at least 3")
    if not np.all(np.diff(t) > 0):
        bad = int(np.argmax(np.diff(t) <= 0)) + 1
        raise TelemetryError(f"telemetry {path}: time is not strictly increasing (sample {bad}: {t[bad]:g} s after "
                             f"{t[bad - 1]:g} s)")
    xy = np.column_stack([values["x"], values["y"]])
    return Telemetry(str(path), t - t[0], xy, _speed(values, xy, t))


def read_columns(path: Path, topic: str = "") -> dict[str, np.ndarray]:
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


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    try:
        lines = [line for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as err:
        raise TelemetryError(f"telemetry {path}: cannot be read ({err})") from None
    if not lines:
        raise TelemetryError(f"telemetry {path}: empty")
    header = [h.strip() for h in next(csv.reader([lines[0].lstrip("#")]))]
    if all(_is_number(h) for h in header):
        raise TelemetryError(f"telemetry {path}: the first line is data, not a header naming the columns")
    cells: list[list[float]] = []
    for number, row in enumerate(csv.reader(io.StringIO("\n".join(lines[1:]))), start=2):
        if row and row[0].lstrip().startswith("#"):
            continue
        if len(row) != len(header):
            raise TelemetryError(f"telemetry {path}: line {number} has {len(row)} fields, the header {len(header)}")
        cells.append([_number(cell) for cell in row])
    data = np.array(cells, dtype=np.float64).reshape(len(cells), len(header))
    return {name: data[:, k] for k, name in enumerate(header)}


def _read_parquet(path: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as err:  # pyarrow raises many types for a bad file; any of them means the same to a user
        raise TelemetryError(f"telemetry {path}: not a readable Parquet file ({type(err).__name__})") from None
    out = {}
    for name in table.column_names:
        column = table.column(name)
        try:
            out[name] = np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)
        except (TypeError, ValueError):
            continue  # a text column is no role's; it is skipped, and named if a mapping asks for it
    return out


def _resolve(columns: dict[str, np.ndarray], mapping: ColumnMap, path: Path) -> dict[str, str]:
    """Role → source column name."""
    roles = {}
    for role in ROLES:
        wanted = mapping.columns.get(role)
        if wanted is not None:
            found = wanted if wanted in columns else find_column(columns, (wanted,), role, path, mapped=True)
            if found is None:
                raise TelemetryError(f"telemetry {path}: --column {role}={wanted}: no such numeric column "
                                     f"(found: {', '.join(columns)})")
            roles[role] = found
            continue
        found = find_column(columns, DEFAULT_NAMES[role], role, path)
        if found is not None:
            roles[role] = found
    return roles


def find_column(columns: dict[str, np.ndarray], names: tuple[str, ...], role: str, path: Path,
                mapped: bool = False) -> str | None:
    """The column whose name (unit aside, case-insensitive) is one of ``names``, in their order; else the one
    whose dotted path ends in it. Two paths ending in the same name are refused as ambiguous."""
    bare = {column: split_name(column)[0].lower() for column in columns}
    for name in (split_name(n)[0].lower() for n in names):
        exact = [column for column, b in bare.items() if b == name]
        if exact:
            return exact[0]
        tails = [column for column, b in bare.items() if b.rsplit(".", 1)[-1] == name]
        if len(tails) > 1:
            flag = f"--column {role}={names[0]}" if mapped else f"--column {role}=NAME"
            raise TelemetryError(f"telemetry {path}: {flag}: several columns could be {role} ({', '.join(tails)}); "
                                 "name one in full")
        if tails:
            return tails[0]
    return None


def to_si(values: np.ndarray, kind: str | None, column: str, path: Path) -> np.ndarray:
    """``values`` of ``column`` in SI, by the unit in its name (none: already SI); ``kind`` is a key of
    :data:`UNITS`, or ``None`` for a quantity kept in its own units (a pedal's %, a brake pressure)."""
    unit = split_name(column)[1]
    table = UNITS.get(kind, {}) if kind else {}
    if kind and unit is not None and unit.lower() not in table:
        raise TelemetryError(f"telemetry {path}: column {column!r}: unit {unit!r} is not a {kind} unit "
                             f"({', '.join(table)})")
    if not np.all(np.isfinite(values)):
        bad = int(np.argmax(~np.isfinite(values)))
        raise TelemetryError(f"telemetry {path}: column {column!r} is not a number at sample {bad}")
    return values * (table[unit.lower()] if kind and unit is not None else 1.0)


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
