"""Columns from one topic of an MCAP file whose messages are JSON (s2s's own logs, Foxglove's JSON schemas).

Each message is flattened: a nested object's numeric fields are named by their dotted path
(``pose.position.x``); arrays and text are left out. ``log_time(ns)`` is the message's log time. A field a
message lacks is a missing value (NaN), reported by the role that reads it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader

from s2s.core.telemetry.table import TelemetryError

STATE_TOPIC = "/vehicle/state"  # s2s's own physics-rate log (s2s.core.data.mcap_log)
LOG_TIME = "log_time(ns)"


def read_topic(path: Path, topic: str = "") -> dict[str, np.ndarray]:
    """``{column: [N]}`` from the messages of ``topic`` (default: ``/vehicle/state``, else the only JSON
    topic). A file without a summary section (a recorder that stopped early) is scanned message by message."""
    try:
        with open(path, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            encodings = {c.topic: c.message_encoding for c in summary.channels.values()} if summary else None
            rows: dict[str, list[dict[str, float]]] = {}
            seen: dict[str, str] = {}
            for _schema, channel, message in reader.iter_messages(log_time_order=summary is not None):
                seen.setdefault(channel.topic, channel.message_encoding)
                if channel.message_encoding == "json" and (not topic or channel.topic == topic):
                    row = {LOG_TIME: float(message.log_time)}
                    _flatten(json.loads(message.data), "", row)
                    rows.setdefault(channel.topic, []).append(row)
    except (McapError, OSError, ValueError, RecursionError, EOFError) as err:
        raise TelemetryError(f"telemetry {path}: not a readable MCAP file ({type(err).__name__}: {err})") from None
    chosen = _topic(encodings if encodings is not None else seen, topic, path)
    messages = rows.get(chosen, [])
    if not messages:
        raise TelemetryError(f"telemetry {path}: topic {chosen} has no messages")
    names = list(dict.fromkeys(name for row in messages for name in row))
    return {name: np.array([row.get(name, np.nan) for row in messages], dtype=np.float64) for name in names}


def _topic(encodings: dict[str, str], topic: str, path: Path) -> str:
    """The topic to read, given each topic's message encoding."""
    json_topics = sorted(name for name, encoding in encodings.items() if encoding == "json")
    if topic:
        if topic not in encodings:
            known = ", ".join(sorted(encodings)) or "none"
            raise TelemetryError(f"telemetry {path}: no topic {topic} (topics: {known})")
        if encodings[topic] != "json":
            raise TelemetryError(f"telemetry {path}: topic {topic} is {encodings[topic]}-encoded; s2s reads JSON "
                                 "messages")
        return topic
    if STATE_TOPIC in json_topics:
        return STATE_TOPIC
    if len(json_topics) == 1:
        return json_topics[0]
    raise TelemetryError(f"telemetry {path}: name the topic to read with --topic (JSON topics: "
                         f"{', '.join(json_topics) or 'none'})")


def _flatten(value: Any, prefix: str, out: dict[str, float]) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{prefix}.{key}" if prefix else str(key), out)
    elif isinstance(value, (int, float)) and not isinstance(value, bool) and prefix:
        out[prefix] = float(value)
