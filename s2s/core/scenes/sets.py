"""The named scene sets: the training distribution and two fixed evaluation sets.

Each set draws scene ``i`` from its own random stream ``(stream, seed, i)``: the evaluation sets use
streams the training set never touches, so no evaluation scene is a training scene whatever seed a
training run picks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2s.core.scenes.generator import FIRST_STEP, KINDS, TURNING_KINDS, generate_scene
from s2s.core.scenes.scene import Scene, SceneError

MAX_ATTEMPTS = 20


@dataclass(frozen=True)
class SceneSet:
    """How a named set is drawn."""

    stream: int
    kinds: dict[str, float]
    count: int
    ego_only: bool = False  # control only vehicle 0 (Waymo E2E-style scenes) instead of every movable one
    ice_from_s: float | None = None  # the surface schedule its evaluation uses by default
    min_turn_deg: float = 0.0  # vehicle 0 must turn at least this much while controlled (turning scenes)
    seed: int | None = None  # fixed for evaluation sets; None = the caller's seed


SETS = {
    "train": SceneSet(stream=0, kinds=KINDS, count=1000),
    "mini-val": SceneSet(stream=1, kinds=KINDS, count=150, seed=0),
    "turning": SceneSet(stream=2, kinds=TURNING_KINDS, count=200, ego_only=True, ice_from_s=3.0, seed=0,
                        min_turn_deg=60.0),
}


def generate_set(name: str, count: int | None = None, seed: int = 0, steps: int = 91,
                 vehicles: int = 6) -> list[Scene]:
    """Scenes of the named set; ``count`` defaults to the set's size, ``seed`` matters for ``train`` only."""
    if name not in SETS:
        raise SceneError(f"scene set {name!r} is unknown; known: {', '.join(SETS)}")
    spec = SETS[name]
    seed = spec.seed if spec.seed is not None else seed
    kinds, weights = list(spec.kinds), np.array(list(spec.kinds.values()))
    scenes = []
    for i in range(spec.count if count is None else count):
        for attempt in range(MAX_ATTEMPTS):
            rng = np.random.default_rng([spec.stream, seed, i, attempt])
            kind = kinds[rng.choice(len(kinds), p=weights / weights.sum())]
            scene = generate_scene(rng, kind, f"{name}-{seed}-{i:05d}", steps, vehicles=vehicles)
            if spec.ego_only:
                scene = scene.with_controlled(scene.controlled & (np.arange(scene.agents) == 0))
            if scene.controlled.any() and _turn_deg(scene) >= spec.min_turn_deg:
                break
        scenes.append(scene)
    return scenes


def _turn_deg(scene: Scene) -> float:
    """Heading change (degrees) of vehicle 0 between the first control step and the scene's end."""
    heading = np.unwrap(scene.traj[0, FIRST_STEP:, 2])
    return float(np.degrees(abs(heading[-1] - heading[0])))
