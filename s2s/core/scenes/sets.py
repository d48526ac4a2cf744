"""The named scene sets: the training distribution and two fixed evaluation sets.

Each set draws scene ``i`` from its own random stream ``(stream, seed, i)``: the evaluation sets use
streams the training set never touches, so no evaluation scene is a training scene whatever seed a
training run picks. The train set may mix in road courses (:func:`with_road_courses`); the evaluation
sets are the WOMD-like kinds alone, like WOMD Mini Val.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2s.core.scenes.generator import FIRST_STEP, SCENE_KINDS, ROAD_COURSE, TURNING_SCENE_KINDS, generate_scene
from s2s.core.scenes.scene import Scene, SceneError

MAX_ATTEMPTS = 20
# Road courses in the train set: WOMD-like driving rarely corners at circuit speeds, and a policy that never
# saw 25–35 m/s through 50–250 m radii cuts such corners (docs/scenes.md, "road courses").
ROAD_COURSE_SHARE = 0.2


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
    takes_road_courses: bool = False  # the share of road courses asked for applies to this set


SETS = {
    "train": SceneSet(stream=0, kinds=SCENE_KINDS, count=1000, takes_road_courses=True),
    "mini-val": SceneSet(stream=1, kinds=SCENE_KINDS, count=150, seed=0),
    "turning": SceneSet(stream=2, kinds=TURNING_SCENE_KINDS, count=200, ego_only=True, ice_from_s=3.0, seed=0,
                        min_turn_deg=60.0),
}


def with_road_courses(kinds: dict[str, float], share: float) -> dict[str, float]:
    """``kinds`` scaled to ``1 − share`` of the odds, with road courses taking ``share``."""
    total = sum(kinds.values())
    mixed = {kind: (1.0 - share) * weight / total for kind, weight in kinds.items()}
    return {**mixed, ROAD_COURSE: share} if share > 0 else mixed


def generate_set(name: str, count: int | None = None, seed: int = 0, steps: int = 91,
                 vehicles: int = 6, road_courses: float = ROAD_COURSE_SHARE) -> list[Scene]:
    """Scenes of the named set; ``count`` defaults to the set's size, ``seed`` and ``road_courses`` (the
    share of road-course scenes, in [0, 1)) matter for ``train`` only."""
    if name not in SETS:
        raise SceneError(f"scene set {name!r} is unknown; known: {', '.join(SETS)}")
    spec = SETS[name]
    seed = spec.seed if spec.seed is not None else seed
    odds = with_road_courses(spec.kinds, road_courses) if spec.takes_road_courses else spec.kinds
    kinds, weights = list(odds), np.array(list(odds.values()))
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
