"""Scene sets on disk: two Parquet tables and an index (format in ``docs/scenes.md``).

    agents.parquet  one row per (scene, agent, step): scene, agent, step, x, y, yaw, speed, valid,
                    length, width, controlled
    edges.parquet   one row per road-edge segment: scene, x0, y0, x1, y1
    scenes.json     {"format": ..., "scenes": [{"name", "steps", "agents", "dt", "tags"}, ...]}
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from s2s.core import strict_json
from s2s.core.scenes.scene import Scene, SceneError

FORMAT = "s2s.scene-set/1"
AGENTS_FILE, EDGES_FILE, INDEX_FILE = "agents.parquet", "edges.parquet", "scenes.json"


def write_scenes(folder: Path, scenes: list[Scene]) -> None:
    """Write ``scenes`` into ``folder`` (which must exist)."""
    agent_cols: dict[str, list[np.ndarray]] = {k: [] for k in (
        "scene", "agent", "step", "x", "y", "yaw", "speed", "valid", "length", "width", "controlled")}
    edge_cols: dict[str, list[np.ndarray]] = {k: [] for k in ("scene", "x0", "y0", "x1", "y1")}
    for i, sc in enumerate(scenes):
        a, t = sc.valid.shape
        agent_cols["scene"].append(np.full(a * t, i, np.int32))
        agent_cols["agent"].append(np.repeat(np.arange(a, dtype=np.int16), t))
        agent_cols["step"].append(np.tile(np.arange(t, dtype=np.int16), a))
        for j, key in enumerate(("x", "y", "yaw", "speed")):
            agent_cols[key].append(np.where(sc.valid, sc.traj[..., j], np.nan).ravel())
        agent_cols["valid"].append(sc.valid.ravel())
        agent_cols["length"].append(np.repeat(sc.size[:, 0], t).astype(np.float32))
        agent_cols["width"].append(np.repeat(sc.size[:, 1], t).astype(np.float32))
        agent_cols["controlled"].append(np.repeat(sc.controlled, t))
        edge_cols["scene"].append(np.full(len(sc.edges), i, np.int32))
        for j, key in enumerate(("x0", "y0", "x1", "y1")):
            edge_cols[key].append(sc.edges[:, j])
    pq.write_table(pa.table({k: np.concatenate(v) for k, v in agent_cols.items()}), folder / AGENTS_FILE,
                   compression="zstd")
    pq.write_table(pa.table({k: np.concatenate(v) for k, v in edge_cols.items()}), folder / EDGES_FILE,
                   compression="zstd")
    index = [{"name": sc.name, "steps": sc.steps, "agents": sc.agents, "dt": sc.dt, "tags": list(sc.tags)}
             for sc in scenes]
    (folder / INDEX_FILE).write_text(strict_json.dumps({"format": FORMAT, "scenes": index}))


def read_scenes(folder: Path, source: str | None = None) -> list[Scene]:
    """Read a set written by :func:`write_scenes`; any damage raises :class:`SceneError` naming ``source``."""
    source = source or str(folder)
    try:
        document = json.loads((folder / INDEX_FILE).read_text())
        if document.get("format") != FORMAT:
            raise SceneError(f"format {document.get('format')!r}; this s2s reads {FORMAT}")
        index = document["scenes"]
        agents = pq.read_table(folder / AGENTS_FILE).to_pydict()
        edges = pq.read_table(folder / EDGES_FILE).to_pydict()
        arrays = {k: np.asarray(v) for k, v in agents.items()}
        edge_arrays = {k: np.asarray(v) for k, v in edges.items()}
        return [_one_scene(i, entry, arrays, edge_arrays) for i, entry in enumerate(index)]
    except SceneError as err:
        raise SceneError(f"scene set {source}: {err}") from None
    except (OSError, KeyError, TypeError, ValueError, RecursionError, pa.ArrowException) as err:
        raise SceneError(f"scene set {source}: unreadable ({type(err).__name__}: {err})") from None


def _one_scene(i: int, entry: dict, agents: dict[str, np.ndarray], edges: dict[str, np.ndarray]) -> Scene:
    rows = np.flatnonzero(agents["scene"] == i)
    a, t = int(entry["agents"]), int(entry["steps"])
    if len(rows) != a * t:
        raise SceneError(f"scene {entry['name']!r} has {len(rows)} agent rows, expected {a} × {t}")
    order = rows[np.lexsort((agents["step"][rows], agents["agent"][rows]))]
    traj = np.stack([agents[k][order].astype(np.float64) for k in ("x", "y", "yaw", "speed")], -1).reshape(a, t, 4)
    valid = agents["valid"][order].astype(bool).reshape(a, t)
    size = np.stack([agents["length"][order], agents["width"][order]], -1).reshape(a, t, 2)[:, 0].astype(np.float64)
    controlled = agents["controlled"][order].astype(bool).reshape(a, t)[:, 0]
    erows = edges["scene"] == i
    seg = np.stack([edges[k][erows] for k in ("x0", "y0", "x1", "y1")], -1).astype(np.float64).reshape(-1, 4)
    return Scene(str(entry["name"]), np.nan_to_num(traj), valid, size, controlled, seg, float(entry["dt"]),
                 tuple(entry.get("tags", ())))
