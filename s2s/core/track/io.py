"""Track files: JSON (``s2s.track/1``) and CSV, and the tracks shipped with s2s.

JSON::

    {"format": "s2s.track/1", "name": "putnam", "closed": true,
     "x_m": [...], "y_m": [...], "w_left_m": [...], "w_right_m": [...],
     "z_m": [...], "v_ref_mps": [...],            # optional
     "source": "...", "notes": ["..."]}          # optional

CSV: one row per centre-line point, columns ``x_m, y_m, w_left_m, w_right_m`` and optionally ``z_m`` and
``v_ref_mps``; the TUMFTM racetrack-database header ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` is accepted as
is. Lines starting with ``#`` are comments, except a header and ``# closed: false`` (tracks are closed
unless they say so). Docs: docs/tracks.md.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from s2s.core import strict_json
from s2s.core.track.track import Track, TrackError

FORMAT = "s2s.track/1"
SHIPPED = Path(__file__).resolve().parents[2] / "data" / "tracks"
COLUMNS = {"x_m": "x", "y_m": "y", "w_left_m": "w_left", "w_right_m": "w_right", "z_m": "z", "v_ref_mps": "v_ref",
           "w_tr_left_m": "w_left", "w_tr_right_m": "w_right"}
REQUIRED = ("x", "y", "w_left", "w_right")


def shipped_tracks() -> list[str]:
    return sorted(p.stem for p in SHIPPED.glob("*.json"))


def load_track(name_or_path: str | Path) -> Track:
    """A shipped track by name (``putnam``) or a track file (``.json`` or ``.csv``)."""
    path = Path(name_or_path)
    if not path.suffix and (SHIPPED / f"{path.name}.json").exists():
        path = SHIPPED / f"{path.name}.json"
    if not path.exists():
        known = ", ".join(shipped_tracks())
        raise TrackError(f"track {str(name_or_path)!r}: no such file, and not a shipped track ({known})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise TrackError(f"track file {path}: cannot be read ({err})") from None
    if path.suffix.lower() == ".csv":
        return _from_csv(text, path)
    return _from_json(text, path)


def save_track(track: Track, path: Path) -> None:
    """Write ``track`` as ``s2s.track/1`` JSON (coordinates to the millimetre), whole or not at all."""
    path = Path(path)
    if path.is_dir():
        raise TrackError(f"track file {path}: is a folder; name the file to write")
    if not path.parent.is_dir():
        raise TrackError(f"track file {path}: folder {path.parent} does not exist")
    doc: dict = {"format": FORMAT, "name": track.name, "closed": track.closed,
                 "length_m": round(track.length, 3), "source": track.source, "notes": list(track.notes)}
    columns = {"x_m": track.xy[:, 0], "y_m": track.xy[:, 1], "w_left_m": track.w_left, "w_right_m": track.w_right,
               "z_m": track.z, "v_ref_mps": track.v_ref}
    doc.update({key: np.round(v, 3).tolist() for key, v in columns.items() if v is not None})
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(strict_json.dumps(doc, indent=None), encoding="utf-8")
    os.replace(partial, path)


def _from_json(text: str, path: Path) -> Track:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise TrackError(f"track file {path}: not JSON ({err.msg} at line {err.lineno})") from None
    except RecursionError:
        raise TrackError(f"track file {path}: nested too deeply to be a track") from None
    if not isinstance(doc, dict):
        raise TrackError(f"track file {path}: expected a JSON object, got {type(doc).__name__}")
    if doc.get("format", FORMAT) != FORMAT:
        raise TrackError(f"track file {path}: format {doc.get('format')!r}; this s2s reads {FORMAT}")
    columns = {COLUMNS[k]: v for k, v in doc.items() if k in COLUMNS}
    closed = doc.get("closed", True)
    if not isinstance(closed, bool):
        raise TrackError(f"track file {path}: 'closed' must be true or false, got {closed!r}")
    notes = doc.get("notes", [])
    return _build(columns, path, str(doc.get("name") or path.stem), closed, str(doc.get("source", "")),
                  tuple(str(n) for n in notes) if isinstance(notes, list) else ())


def _from_csv(text: str, path: Path) -> Track:
    header, closed, rows = None, True, []
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            body = stripped.lstrip("#").strip()
            if body.replace(" ", "").lower() == "closed:false":
                closed = False
            elif header is None and "x_m" in body:
                header = [c.strip() for c in body.split(",")]
            continue
        if header is None:
            header = [c.strip() for c in stripped.split(",")]
            continue
        rows.append(stripped)
    if header is None:
        raise TrackError(f"track file {path}: no header row (expected x_m,y_m,w_left_m,w_right_m)")
    unknown = [c for c in header if c not in COLUMNS]
    if unknown:
        raise TrackError(f"track file {path}: unknown column(s) {', '.join(unknown)}; "
                         f"known: {', '.join(COLUMNS)}")
    values: dict[str, list] = {COLUMNS[c]: [] for c in header}
    for number, row in enumerate(csv.reader(io.StringIO("\n".join(rows))), start=1):
        if len(row) != len(header):
            raise TrackError(f"track file {path}: data row {number} has {len(row)} fields, header has {len(header)}")
        for column, cell in zip(header, row):
            try:
                values[COLUMNS[column]].append(float(cell))
            except ValueError:
                raise TrackError(f"track file {path}: data row {number}, {column} = {cell!r} is not a number") from None
    return _build(values, path, path.stem, closed, "", ())


def _build(columns: dict, path: Path, name: str, closed: bool, source: str, notes: tuple[str, ...]) -> Track:
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise TrackError(f"track file {path}: missing {', '.join(missing)}")
    for key, value in columns.items():
        if not isinstance(value, list):
            raise TrackError(f"track file {path}: {key} must be a list of numbers")
    xy = list(zip(columns["x"], columns["y"])) if len(columns["x"]) == len(columns["y"]) else None
    if xy is None:
        raise TrackError(f"track file {path}: x has {len(columns['x'])} values, y has {len(columns['y'])}")
    try:
        return Track(name, np.array(xy, dtype=object).astype(np.float64).reshape(-1, 2), columns["w_left"],
                     columns["w_right"], closed, columns.get("z"), columns.get("v_ref"), source, notes)
    except (TypeError, ValueError):
        raise TrackError(f"track file {path}: coordinates must be numbers") from None
    except TrackError as err:
        raise TrackError(f"track file {path}: {err}") from None
