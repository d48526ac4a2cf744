"""Scenes packed into padded tensors on the env's device, so a reset is a gather, not a Python loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from s2s.core import conventions as cv
from s2s.core.scenes.scene import Scene

FAR_M = 1e6  # padding segments sit here: never near a car
# Steps each log is extended past its scene's end, at its last speed and heading: waypoints near the end look
# ahead into them. Holding the last point instead showed the policy a reference that stops where the scene
# stops, and PPO learned to brake into the end of every scene (and missed the goal by a few metres); a
# planner's horizon, and the reference on a track, never ends that way.
LOOKAHEAD_PAD = 20


@dataclass
class SceneBank:
    """``B`` scenes of at most ``A`` agents and ``T`` steps (padding is invalid / far away).

    traj ``[B, A, T + LOOKAHEAD_PAD, 4]`` conventions.REFERENCE (float32, scene frame), each log extended past
    its scene's end at constant velocity; valid ``[B, A, T + LOOKAHEAD_PAD]`` (false on the extension); size
    ``[B, A, 2]`` (m); controlled ``[B, A]``; steps ``[B]``; path_s ``[B, A, T]`` arc length of each log
    (m); edges ``[B, A, S, 4]``: for each agent the road-edge segments nearest its logged path.
    """

    traj: torch.Tensor
    valid: torch.Tensor
    size: torch.Tensor
    controlled: torch.Tensor
    steps: torch.Tensor
    path_s: torch.Tensor
    edges: torch.Tensor
    names: list[str]
    dt: float

    @property
    def scenes(self) -> int:
        return self.traj.shape[0]

    @property
    def max_agents(self) -> int:
        return self.traj.shape[1]

    @property
    def max_controlled(self) -> int:
        return int(self.controlled.sum(1).max())

    @classmethod
    def from_scenes(cls, scenes: list[Scene], device: torch.device, edge_radius_m: float = 12.0) -> SceneBank:
        if not scenes:
            raise ValueError("a scene bank needs at least one scene")
        dts = {sc.dt for sc in scenes}
        if len(dts) != 1:
            raise ValueError(f"scenes have different step lengths {sorted(dts)}; one env runs one rate")
        b, a = len(scenes), max(sc.agents for sc in scenes)
        t = max(sc.steps for sc in scenes) + LOOKAHEAD_PAD
        traj = np.zeros((b, a, t, 4), np.float32)
        valid = np.zeros((b, a, t), bool)
        size = np.ones((b, a, 2), np.float32)
        controlled = np.zeros((b, a), bool)
        near = {(i, j): nearest_edges(sc.edges, sc.traj[j, sc.valid[j]][:, cv.REF_POSITION], edge_radius_m)
                for i, sc in enumerate(scenes) for j in np.flatnonzero(sc.controlled)}
        # As many edge slots as the most crowded log needs: a road course's tight corners or a wide highway
        # put a hundred segments within reach, and a dropped one would be a gap in the wall.
        width = max([1, *(len(segments) for segments in near.values())])
        edges = np.full((b, a, width, 4), FAR_M, np.float32)
        for (i, j), segments in near.items():
            edges[i, j, :len(segments)] = segments
        for i, sc in enumerate(scenes):
            traj[i, :sc.agents, :sc.steps] = sc.traj
            traj[i, :sc.agents, sc.steps:] = _extend(sc.traj[:, -1], t - sc.steps, sc.dt)
            valid[i, :sc.agents, :sc.steps] = sc.valid
            size[i, :sc.agents] = sc.size
            controlled[i, :sc.agents] = sc.controlled
        steps_xy = np.diff(traj[..., cv.REF_POSITION], axis=2)
        step_len = np.linalg.norm(steps_xy, axis=-1) * (valid[..., 1:] & valid[..., :-1])
        path_s = np.concatenate([np.zeros((b, a, 1), np.float32), np.cumsum(step_len, axis=2)], axis=2)
        as_t = lambda x: torch.as_tensor(x, device=device)  # noqa: E731
        return cls(as_t(traj), as_t(valid), as_t(size), as_t(controlled),
                   as_t(np.array([sc.steps for sc in scenes], np.int64)), as_t(path_s.astype(np.float32)),
                   as_t(edges), [sc.name for sc in scenes], float(dts.pop()))


def _extend(last: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """``[A, steps, 4]`` REFERENCE points continuing each agent's last point ``[A, 4]`` at its speed and heading."""
    k = np.arange(1, steps + 1, dtype=np.float64)[None, :] * dt
    out = np.repeat(last[:, None, :], steps, axis=1).astype(np.float64)
    run = last[:, None, cv.REF_SPEED] * k
    out[..., cv.REF_X] += run * np.cos(last[:, None, cv.REF_YAW])
    out[..., cv.REF_Y] += run * np.sin(last[:, None, cv.REF_YAW])
    return out


def nearest_edges(edges: np.ndarray, path: np.ndarray, radius: float) -> np.ndarray:
    """The segments ``[S, 4]`` within ``radius`` m of the polyline ``path [P, 2]``, nearest first.

    A car that strays farther than ``radius`` from its log has diverged long before it could reach an
    edge left out, so the off-road test loses nothing a finished episode would have seen.
    """
    if len(edges) == 0 or len(path) == 0:
        return edges[:0]
    a, b = edges[:, None, :2], edges[:, None, 2:]
    ab = b - a
    t = np.clip(((path[None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(path[None] - (a + t[..., None] * ab), axis=-1).min(1)
    order = np.argsort(dist)
    order = order[dist[order] <= radius]
    return edges[order]
