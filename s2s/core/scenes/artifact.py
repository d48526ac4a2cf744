"""Scene sets as registry artifacts (kind ``scenes``): publish, find by set name, load."""

from __future__ import annotations

from s2s.core.registry import Registry, Version
from s2s.core.scenes.io import read_scenes, write_scenes
from s2s.core.scenes.render import render_scenes
from s2s.core.scenes.scene import Scene
from s2s.core.scenes.sets import ROAD_COURSE_SHARE, SETS, generate_set

PREVIEW_FILE = "preview.png"
PREVIEW_SCENES = 12


def publish_scenes(registry: Registry, name: str, scenes: list[Scene], config: dict, set_name: str,
                   ice_from_s: float | None, skipped: list[str] = ()) -> Version:
    """Publish ``scenes`` with a preview; metadata ``set``, ``count``, ``steps``, ``ice_from_s`` (and the
    names of ``skipped`` input scenes, which had nothing to control)."""
    metrics = {"scenes": len(scenes), "vehicles": int(sum(sc.agents for sc in scenes)),
               "controlled": int(sum(sc.controlled.sum() for sc in scenes)), "skipped": len(skipped)}
    with registry.publish(name, "scenes", config=config, metrics=metrics) as out:
        write_scenes(out.path, scenes)
        render_scenes(scenes[:PREVIEW_SCENES], out.path / PREVIEW_FILE, title=name)
        out.metadata.update(set=set_name, count=len(scenes), ice_from_s=ice_from_s,
                            steps=max(sc.steps for sc in scenes), **({"skipped": list(skipped)} if skipped else {}))
    assert out.version is not None
    return out.version


def generated_set(registry: Registry, set_name: str, count: int = 0, seed: int = 0, steps: int = 91,
                  vehicles: int = 6, name: str = "", config: dict | None = None,
                  road_courses: float = ROAD_COURSE_SHARE) -> Version:
    """Generate a named set and publish it (as ``scenes-<set>`` unless ``name``)."""
    scenes = generate_set(set_name, count or None, seed, steps, vehicles, road_courses)
    config = config or {"set": set_name, "count": count, "seed": seed, "steps": steps, "vehicles": vehicles,
                        "road_courses": road_courses}
    return publish_scenes(registry, name or f"scenes-{set_name}", scenes, config, set_name,
                          SETS[set_name].ice_from_s)


def scene_set(registry: Registry, set_name: str, count: int = 0, seed: int = 0) -> Version:
    """The newest ``scenes`` artifact of a named set, generated and published first if there is none."""
    newest = registry.newest("scenes", where=lambda v: v.metadata.get("set") == set_name)
    if newest is not None:
        return registry.get(newest.ref, kind="scenes")
    return generated_set(registry, set_name, count, seed)


def load_scene_artifact(version: Version) -> list[Scene]:
    return read_scenes(version.root, source=version.ref)
