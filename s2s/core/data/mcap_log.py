"""The raw physics-rate log: an MCAP file that opens in Foxglove.

Topics (JSON messages with JSON schemas; times are nanoseconds of simulated time since the log began):

| topic | schema | rate |
|---|---|---|
| ``/vehicle/state`` | ``s2s.VehicleState`` — full state, controls, per-wheel load, slip, μ | physics (200 Hz) |
| ``/vehicle/pose`` | ``foxglove.PoseInFrame`` — the car in frame ``world`` | ``viz_hz`` |
| ``/tf`` | ``foxglove.FrameTransform`` — ``world`` → ``base_link`` | ``viz_hz`` |
| ``/surface`` | ``foxglove.SceneUpdate`` — the ice patches as outlined regions | once, at the start |
| ``/episode`` | ``s2s.Episode`` — episode id and layout when an episode starts, the reason when it ends | per episode |

The file is written as ``<name>.mcap.partial`` with zstd chunks and chunk and data CRCs, and renamed to
``<name>.mcap`` only once finished, so a killed writer never leaves a file that looks complete.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from s2s.core import strict_json
from s2s.core.errors import S2SError

PARTIAL_SUFFIX = ".partial"

_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
# The 200 Hz message is formatted from a template: several times faster than json.dumps, and the fixed
# precision per quantity (0.1 mm, 10 µrad, 0.1 N, …) keeps the log to about half the size of full floats.
# The dataset's Parquet keeps full precision.
_PRECISION = {"t": 4, "x": 4, "y": 4, "z": 4, "roll": 5, "pitch": 5, "yaw": 5, "vx": 4, "vy": 4, "vz": 4,
              "roll_rate": 5, "pitch_rate": 5, "yaw_rate": 5, "ax": 3, "ay": 3, "tau": 4, "delta": 4,
              "steer_rad": 5, "surface": None}
_WHEEL_PRECISION = {"fz": 1, "fx": 1, "fy": 1, "slip_ratio": 4, "slip_angle": 5, "omega": 3, "mu": 3, "surface": None}
_STATE_FIELDS = tuple(_PRECISION)
_WHEELS = {"type": "object", "properties": {
    k: {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4} for k in _WHEEL_PRECISION}}


def _fmt(precision: int | None) -> str:
    return "%d" if precision is None else f"%.{precision}f"


_STATE_TEMPLATE = (
    '{"episode":%d,'
    + ",".join(f'"{k}":{_fmt(p)}' for k, p in _PRECISION.items())
    + ',"wheels":{'
    + ",".join(f'"{k}":[' + ",".join([_fmt(p)] * 4) + "]" for k, p in _WHEEL_PRECISION.items())
    + "}}"
)

SCHEMAS: dict[str, dict[str, Any]] = {
    "s2s.VehicleState": {
        "title": "s2s.VehicleState", "type": "object",
        "description": "The car at one physics step: world pose, body-frame velocities, commands, wheels (SI).",
        "properties": {"episode": {"type": "integer"}, **{k: {"type": "number"} for k in _STATE_FIELDS},
                       "wheels": _WHEELS},
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    },
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT},
    },
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate", "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {"type": "array", "items": {"type": "object", "properties": {
                "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
                "lifetime": _TIME, "frame_locked": {"type": "boolean"},
                "metadata": {"type": "array", "items": {"type": "object"}},
                "lines": {"type": "array", "items": {"type": "object", "properties": {
                    "type": {"type": "integer"}, "pose": _POSE, "thickness": {"type": "number"},
                    "scale_invariant": {"type": "boolean"},
                    "points": {"type": "array", "items": _VEC3}, "color": _COLOR,
                    "colors": {"type": "array"}, "indices": {"type": "array"}}}},
                **{k: {"type": "array"} for k in ("arrows", "cubes", "spheres", "cylinders", "triangles", "texts",
                                                  "models")},
            }}},
        },
    },
    "s2s.Episode": {
        "title": "s2s.Episode", "type": "object",
        "properties": {"episode": {"type": "integer"}, "event": {"type": "string", "enum": ["start", "end"]},
                       "layout": {"type": "string"}, "reason": {"type": "string"}},
    },
}
TOPICS = {"/vehicle/state": "s2s.VehicleState", "/vehicle/pose": "foxglove.PoseInFrame",
          "/tf": "foxglove.FrameTransform", "/surface": "foxglove.SceneUpdate", "/episode": "s2s.Episode"}
ICE_BLUE = (0.3, 0.6, 1.0, 1.0)


# What a damaged file raises inside the mcap reader (CRC mismatches are ValueErrors; zstd has its own).
_READ_ERRORS = (McapError, OSError, ValueError, struct.error, zstandard.ZstdError)


class LogError(S2SError):
    """An MCAP log that cannot be read or fails its CRC checks."""


class RawLogWriter:
    """Writes one MCAP log; use as a context manager so a clean exit finishes and renames it."""

    def __init__(self, path: Path, metadata: dict[str, str], extra_topics: dict[str, tuple[str, dict]] | None = None):
        """``extra_topics``: ``{topic: (schema name, JSON schema)}`` beyond :data:`TOPICS` (a stage's own
        messages, or more ``foxglove.SceneUpdate`` drawings)."""
        self.path = path
        self.partial = path.with_name(path.name + PARTIAL_SUFFIX)
        # A new file, never a truncated old one: a retried task's dead attempt may still hold the old one open.
        self.partial.unlink(missing_ok=True)
        self._file = open(self.partial, "xb")
        self._writer = Writer(self._file, chunk_size=1 << 20, compression=CompressionType.ZSTD,
                              index_types=IndexType.ALL, enable_crcs=True, enable_data_crcs=True)
        self._writer.start(profile="", library="s2s")
        self._channels = {}
        topics = {topic: (name, SCHEMAS[name]) for topic, name in TOPICS.items()} | (extra_topics or {})
        schema_ids: dict[str, int] = {}
        for topic, (name, schema) in topics.items():
            if name not in schema_ids:
                schema_ids[name] = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_ids[name])
        self._sequence = 0
        self._writer.add_metadata("s2s", metadata)

    def write(self, topic: str, time_ns: int, message: dict[str, Any]) -> None:
        self._sequence += 1
        self._writer.add_message(self._channels[topic], log_time=time_ns, publish_time=time_ns,
                                 sequence=self._sequence, data=strict_json.dumps(message, indent=None).encode())

    def write_state(self, time_ns: int, episode: int, state: Any) -> None:
        w = state.wheels
        values = (episode, *(getattr(state, k) for k in _STATE_FIELDS), *w.fz, *w.fx, *w.fy, *w.slip_ratio,
                  *w.slip_angle, *w.omega, *w.mu, *w.surface)
        if not math.isfinite(math.fsum(values)):  # the template would write "nan": strict JSON has null
            self.write("/vehicle/state", time_ns, self._state_message(values))
            return
        self._sequence += 1
        self._writer.add_message(self._channels["/vehicle/state"], log_time=time_ns, publish_time=time_ns,
                                 sequence=self._sequence, data=(_STATE_TEMPLATE % values).encode())

    @staticmethod
    def _state_message(values: tuple) -> dict[str, Any]:
        """The template's message as a dict (for a state holding a non-finite value, written as null)."""
        episode, rest = values[0], list(values[1:])
        message: dict[str, Any] = {"episode": episode}
        for key in _STATE_FIELDS:
            message[key] = rest.pop(0)
        message["wheels"] = {key: [rest.pop(0) for _ in range(4)] for key in _WHEEL_PRECISION}
        return message

    def write_pose(self, time_ns: int, state: Any) -> None:
        stamp = {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}
        position = {"x": round(state.x, 6), "y": round(state.y, 6), "z": round(state.z, 6)}
        rotation = _quaternion(state.roll, state.pitch, state.yaw)
        self.write("/vehicle/pose", time_ns, {"timestamp": stamp, "frame_id": "world",
                                              "pose": {"position": position, "orientation": rotation}})
        self.write("/tf", time_ns, {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "base_link",
                                    "translation": position, "rotation": rotation})

    def write_surface(self, time_ns: int, patches: list[dict[str, Any]]) -> None:
        """The surface map's patches (``SurfaceMap.to_json()["patches"]``) as closed blue outlines."""
        self.write_lines("/surface", time_ns, [(f"patch-{i}", p["polygon"], True, ICE_BLUE, {"surface": p["surface"]})
                                               for i, p in enumerate(patches)])

    def write_lines(self, topic: str, time_ns: int,
                    lines: list[tuple[str, Any, bool, tuple[float, float, float, float], dict[str, str]]],
                    thickness: float = 0.5) -> None:
        """A ``foxglove.SceneUpdate`` of polylines in frame ``world``: ``(id, [[x, y], …], closed, rgba,
        metadata)`` each (a closed one is drawn as a loop)."""
        stamp = {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}
        entities = [{
            "timestamp": stamp, "frame_id": "world", "id": name, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [{"key": k, "value": str(v)} for k, v in meta.items()],
            # foxglove LineType: 0 LINE_STRIP, 1 LINE_LOOP
            "lines": [{"type": 1 if closed else 0, "pose": {"position": {"x": 0, "y": 0, "z": 0},
                                                             "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                       "thickness": thickness, "scale_invariant": False,
                       "points": [{"x": float(x), "y": float(y), "z": 0.02} for x, y in points],
                       "color": dict(zip("rgba", rgba)), "colors": [], "indices": []}],
            **{k: [] for k in ("arrows", "cubes", "spheres", "cylinders", "triangles", "texts", "models")},
        } for name, points, closed, rgba, meta in lines]
        self.write(topic, time_ns, {"deletions": [], "entities": entities})

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS (called at episode ends): what a kill can lose stays
        within the current episode, and ``recover_log`` gets everything before it."""
        self._writer.flush()
        self._file.flush()

    def finish(self) -> None:
        """Write the summary and footer, fsync, and rename to the final name."""
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.partial, self.path)

    def abandon(self) -> None:
        """Close without finishing; the ``.partial`` file stays for recovery."""
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> RawLogWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish()
        else:
            self.abandon()


def read_log(path: Path, topics: list[str] | None = None) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """``(topic, log_time_ns, message)`` in log-time order, with every CRC validated."""
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            for _schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                yield channel.topic, message.log_time, json.loads(message.data)
    except FileNotFoundError:
        raise LogError(f"log {path}: not found") from None
    except _READ_ERRORS as err:
        raise LogError(f"log {path}: unreadable or corrupted ({type(err).__name__}: {err})") from None


def recover_log(path: Path, out: Path | None = None) -> dict[str, Any]:
    """Rebuild a finished, indexed MCAP file from a damaged or unfinished one (a killed writer's
    ``.partial`` file): every record up to the first unreadable one is kept, in order, CRCs validated.

    Returns ``{"path", "messages", "topics", "stopped"}`` — where the scan stopped and why.
    """
    target = out or path.with_name(path.name.removesuffix(PARTIAL_SUFFIX).removesuffix(".mcap") + ".recovered.mcap")
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    messages: list[Any] = []
    metadata: list[Any] = []
    stopped = "end of file"
    try:
        with open(path, "rb") as fh:
            for record in StreamReader(fh, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    messages.append(record)
                elif isinstance(record, Metadata):
                    metadata.append(record)
    except FileNotFoundError:
        raise LogError(f"log {path}: not found") from None
    except _READ_ERRORS as err:
        stopped = f"{type(err).__name__}: {err}"
    if not channels:
        raise LogError(f"log {path}: nothing recoverable (no channel record before the damage; {stopped})")
    with open(target, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        writer.start(profile="", library="s2s-recover")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in schemas.items()}
        channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                                    c.metadata) for cid, c in channels.items()}
        for m in metadata:
            writer.add_metadata(m.name, m.metadata)
        for m in messages:
            writer.add_message(channel_ids[m.channel_id], log_time=m.log_time, publish_time=m.publish_time,
                               sequence=m.sequence, data=m.data)
        writer.finish()
        fh.flush()
        os.fsync(fh.fileno())
    topics: dict[str, int] = {}
    for m in messages:
        topics[channels[m.channel_id].topic] = topics.get(channels[m.channel_id].topic, 0) + 1
    return {"path": str(target), "messages": len(messages), "topics": topics, "stopped": stopped}


def log_summary(path: Path) -> dict[str, Any]:
    """Message counts per topic and the time span, from the file's summary section (CRC-checked)."""
    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh, validate_crcs=True).get_summary()
    except _READ_ERRORS as err:
        raise LogError(f"log {path}: unreadable or corrupted ({type(err).__name__}: {err})") from None
    if summary is None or summary.statistics is None:
        raise LogError(f"log {path}: has no summary section (not finished?)")
    stats = summary.statistics
    counts = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    return {"messages": stats.message_count, "topics": counts,
            "start_ns": stats.message_start_time, "end_ns": stats.message_end_time}


def _quaternion(roll: float, pitch: float, yaw: float) -> dict[str, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return {"x": sr * cp * cy - cr * sp * sy, "y": cr * sp * cy + sr * cp * sy,
            "z": cr * cp * sy - sr * sp * cy, "w": cr * cp * cy + sr * sp * sy}
