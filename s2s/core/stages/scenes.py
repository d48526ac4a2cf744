"""``s2s scenes``: generate, import and draw the driving scenes policies train and are evaluated on.

    s2s scenes generate train --count 1000 --seed 0
    s2s scenes generate mini-val                        # the fixed evaluation sets: mini-val, turning
    s2s scenes import ~/womd-json/ --name womd-mini      # GPUDrive scenario JSON (e.g. converted WOMD)
    s2s scenes show scenes-mini-val --out mini-val.png

Published artifact (kind ``scenes``, default name ``scenes-<set>``)::

    agents.parquet, edges.parquet, scenes.json   the scene set (docs/scenes.md)
    preview.png                                  the first scenes, drawn

Metadata: ``set`` (train, mini-val, turning or imported), ``count``, ``ice_from_s`` (the surface schedule an
evaluation on this set uses by default).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from s2s.core.config import Config, option
from s2s.core.errors import ConfigError, S2SError
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import check_name
from s2s.core.scenes.artifact import generated_set, publish_scenes
from s2s.core.scenes.gpudrive import load_gpudrive_dir
from s2s.core.scenes.scene import FIRST_STEP
from s2s.core.scenes.sets import ROAD_COURSE_SHARE, SETS


@dataclass(frozen=True)
class ScenesConfig(Config):
    """Which scenes to make."""

    set: str = option("train", "Named set: train, mini-val or turning.", choices=tuple(SETS))
    count: int = option(0, "Scenes to generate; 0 = the set's size (train 1000, mini-val 150, turning 200).",
                        ge=0)
    seed: int = option(0, "Seed of the train set (the evaluation sets have fixed seeds of their own).", ge=0)
    steps: int = option(91, "Steps per scene at 10 Hz (WOMD: 91).", ge=FIRST_STEP + 11)
    vehicles: int = option(6, "Vehicles placed per scene before overlapping logs are dropped.", ge=1, le=32)
    road_courses: float = option(ROAD_COURSE_SHARE, "Share of the train set drawn as road courses (circuit speeds and "
                                      "corners, docs/scenes.md); 0 = the WOMD-like kinds alone, as the paper "
                                      "trains. The evaluation sets never have any.", ge=0, lt=1)
    name: str = option("", "Artifact name; empty means scenes-<set>.")

    def validate(self) -> None:
        self.check_with(name=lambda v: v and check_name(v))
        if self.road_courses != ROAD_COURSE_SHARE and not SETS[self.set].takes_road_courses:
            raise ConfigError(f"ScenesConfig.road_courses: the {self.set} set is fixed and has no road courses; "
                              f"only the train set takes a share")

    @property
    def artifact_name(self) -> str:
        return self.name or f"scenes-{self.set}"


@dataclass(frozen=True)
class ImportConfig(Config):
    """Scenes brought from GPUDrive's scenario JSON."""

    paths: tuple[str, ...] = option((), "Scenario JSON files or folders of them.")
    name: str = option("scenes-imported", "Artifact name.")
    ice_from_s: float = option(-1.0, "Surface schedule evaluations on this set use by default: ice from this "
                                     "scene time (s) on; negative = asphalt.")

    def validate(self) -> None:
        if not self.paths:
            raise ConfigError("ImportConfig.paths: give at least one scenario JSON file or folder")
        self.check_with(name=check_name)


def run(cfg: ScenesConfig, registry: Registry, show_progress: bool = True) -> Version:
    registry.check_publishable(cfg.artifact_name, "scenes")
    return generated_set(registry, cfg.set, cfg.count, cfg.seed, cfg.steps, cfg.vehicles, name=cfg.artifact_name,
                         config=cfg.to_dict(), road_courses=cfg.road_courses)


def run_import(cfg: ImportConfig, registry: Registry, show_progress: bool = True) -> Version:
    registry.check_publishable(cfg.name, "scenes")
    loaded = load_gpudrive_dir([Path(p) for p in cfg.paths])
    scenes = [sc for sc in loaded if sc.controlled.any()]
    if not scenes:
        raise S2SError(f"scenes {', '.join(cfg.paths)}: no vehicle is valid from step {FIRST_STEP} to the end "
                       f"and moves at least 5 m; nothing to control")
    skipped = [sc.name for sc in loaded if not sc.controlled.any()]
    if skipped:  # a folder may mix scenes with and without a controllable vehicle: say which were left out
        print(f"scenes import: skipped {len(skipped)} of {len(loaded)} scenes with nothing to control: "
              f"{', '.join(skipped[:5])}{' …' if len(skipped) > 5 else ''}", file=sys.stderr)
    ice = cfg.ice_from_s if cfg.ice_from_s >= 0 else None
    return publish_scenes(registry, cfg.name, scenes, cfg.to_dict(), "imported", ice, skipped=skipped)
