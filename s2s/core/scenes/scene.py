"""A driving scene: logged vehicle trajectories at a fixed rate and the road edges around them.

Everything is in one local metric frame (x east, y north, metres), origin near the scene's centre, so
float32 keeps centimetre resolution inside the env. See ``docs/scenes.md`` for the stored format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from s2s.core.errors import S2SError

# GPUDrive's static threshold is 0.2 m; a car that moves less than this is scenery, not a tracking task.
MIN_PATH_M = 5.0
FIRST_STEP = 10  # control starts here; earlier steps seed the dynamics history (WOMD logs 1.1 s of past)


class SceneError(S2SError):
    """A scene (file, set or array) that cannot be used."""


@dataclass(frozen=True, eq=False)
class Scene:
    """One scene. Arrays are numpy, read-only by convention.

    traj        ``[A, T, 4]`` float64, conventions.REFERENCE per agent and step: x, y (m), yaw (rad), speed (m/s)
    valid       ``[A, T]`` bool: the log holds that agent at that step
    size        ``[A, 2]`` float64: length, width (m)
    controlled  ``[A]`` bool: agents a policy drives; the others replay their logs
    edges       ``[S, 4]`` float64 road-edge segments (x0, y0, x1, y1), m
    dt          seconds between steps (0.1 for WOMD-like scenes)
    tags        free-form labels, e.g. ``("intersection", "turn-left")``
    """

    name: str
    traj: np.ndarray
    valid: np.ndarray
    size: np.ndarray
    controlled: np.ndarray
    edges: np.ndarray
    dt: float = 0.1
    tags: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        a, t = self.valid.shape if self.valid.ndim == 2 else (-1, -1)
        problems = []
        if self.traj.shape != (a, t, 4):
            problems.append(f"traj has shape {self.traj.shape}, valid {self.valid.shape}; expected [A, T, 4]")
        if self.size.shape != (a, 2):
            problems.append(f"size has shape {self.size.shape}, expected [{a}, 2]")
        if self.controlled.shape != (a,):
            problems.append(f"controlled has shape {self.controlled.shape}, expected [{a}]")
        if self.edges.ndim != 2 or self.edges.shape[1] != 4:
            problems.append(f"edges has shape {self.edges.shape}, expected [S, 4]")
        if not problems and not np.isfinite(self.traj[self.valid]).all():
            problems.append("a valid trajectory step is NaN or infinite")
        if not problems and not np.isfinite(self.edges).all():
            problems.append("a road edge is NaN or infinite")
        if not problems and (self.size <= 0).any():
            problems.append("a vehicle has a non-positive length or width")
        if not (self.dt > 0):
            problems.append(f"dt = {self.dt} is not positive")
        if problems:
            raise SceneError(f"scene {self.name!r}: {problems[0]}")

    @property
    def agents(self) -> int:
        return self.valid.shape[0]

    @property
    def steps(self) -> int:
        return self.valid.shape[1]

    def path_length(self, agent: int) -> float:
        """Distance (m) the agent's log travels over its valid steps."""
        xy = self.traj[agent, self.valid[agent], :2]
        return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0

    def with_controlled(self, controlled: np.ndarray) -> Scene:
        return Scene(self.name, self.traj, self.valid, self.size, np.asarray(controlled, bool), self.edges,
                     self.dt, self.tags)


def controllable(scene: Scene, first_step: int, min_path_m: float = MIN_PATH_M) -> np.ndarray:
    """``[A]`` bool: agents valid from ``first_step`` to the end whose log moves at least ``min_path_m``.

    Starting at ``first_step`` leaves the log's earlier steps to seed the dynamics history.
    """
    valid_tail = scene.valid[:, first_step:].all(axis=1)
    moving = np.array([scene.path_length(a) >= min_path_m for a in range(scene.agents)], dtype=bool)
    return valid_tail & moving
