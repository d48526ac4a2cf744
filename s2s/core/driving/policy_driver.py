"""Driving by a policy: the states a trained policy drives the high-fidelity car into, for re-distillation
(docs/datasets.md "Policy-driven data").

Each episode lays a fresh road course from the scene generator (the `road-course` kind the policies train
on: straights and eased corners of 25–250 m radius) at a random place and heading in the collection arena,
so on the mixed layout it crosses the arena's ice patches wherever they happen to lie — mid-corner, at the
entry of a braking zone, on a straight. The reference along it is the deployment's computed profile with its
limits drawn per road. The policy drives it through the deployment loop (:func:`s2s.core.transfer.lap.lap_steps`,
the same observation and steering envelope), with optional smooth excitation on its commands. An episode
ends at the road's end or where the deployment would call control lost; the steps up to it are kept,
because the states just before a loss of control are what the driver's data lacks. Evaluation tracks are
never driven here.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from s2s.core.config import Config, option
from s2s.core.driving.controller import Excitation
from s2s.core.driving.session import ControlStep
from s2s.core.errors import ConfigError
from s2s.core.scenes.generator import course_centre
from s2s.core.sim import Simulator
from s2s.core.track.speed import PROFILES, speed_profile
from s2s.core.track.track import Track
from s2s.core.transfer.lap import LapLimits, PolicyController, Start, lap_steps
from s2s.core.transfer.reference import PROJECTION, LapReference

MANEUVER = "policy"  # the dataset's maneuver column for policy-driven steps
TRACK_STEP = 2  # keep every 2nd point of the generator's 0.5 m path: a 1 m centre-line, as shipped tracks
MIN_ARENA_M = 1000.0  # the side of arena a road course of ≥ 700 m fits in (the collection arena's default)


@dataclass(frozen=True)
class PolicyDriverConfig(Config):
    """How a policy drives during `s2s collect --policy`."""

    share: float = option(0.8, "Share of each layout's driving time driven by the policy; the scripted "
                               "driver's maneuvers drive the rest.", ge=0, le=1)
    noise: tuple[float, float] = option((0.05, 0.03), "Stationary std of the smooth excitation added to the "
                                                      "policy's (τ, δ); (0, 0) drives deterministically.")
    noise_time_s: float = option(0.5, "Correlation time of the excitation.", gt=0)
    lateral_fraction: tuple[float, float] = option((0.2, 0.45), "Range of the reference's corner limit, as a "
                                                                "share of μ·g, drawn per road.")
    top_speed_mps: tuple[float, float] = option((18.0, 32.0), "Range of the reference's top speed, drawn per "
                                                              "road.")
    road_width_m: tuple[float, float] = option((9.0, 13.0), "Range of the road's width.")
    slack_m: float = option(6.0, "An episode ends this far beyond the road's edge (the deployment ends at the "
                                 "edge): the slide that leaves the road is data too.", ge=0, le=50)
    lateral_m: float = option(1.0, "Start up to this far left or right of the centre-line.", ge=0)

    def validate(self) -> None:
        if min(self.noise) < 0:
            raise ConfigError(f"PolicyDriverConfig.noise = {self.noise}: a std cannot be negative")
        for label in ("lateral_fraction", "top_speed_mps", "road_width_m"):
            low, high = getattr(self, label)
            if not 0 < low <= high:
                raise ConfigError(f"PolicyDriverConfig.{label} = {getattr(self, label)}: expected a range "
                                  "0 < low ≤ high")
        if self.lateral_fraction[1] > 1:
            raise ConfigError(f"PolicyDriverConfig.lateral_fraction = {self.lateral_fraction}: at most 1")


def drive_policy(sim: Simulator, steps: int, cfg: PolicyDriverConfig, controller: PolicyController,
                 arena_m: float, rng: np.random.Generator) -> Iterator[ControlStep]:
    """Drive ``steps`` control periods with ``controller`` on roads laid in the ``arena_m`` square, a new
    episode on a new road whenever one ends. ``controller`` is built with an :class:`Excitation` from
    :func:`excitation` (or none)."""
    episode, left = -1, steps
    while left > 0:
        episode += 1
        reference = _road(cfg, arena_m, rng)
        start = Start(0.0, float(rng.uniform(-cfg.lateral_m, cfg.lateral_m)), float(rng.uniform(-0.03, 0.03)),
                      float(reference.speed(0.0)) * float(rng.uniform(0.8, 1.0)))
        if isinstance(controller.excitation, Excitation):
            controller.excitation.reset()
        for k, step in enumerate(lap_steps(sim, controller, reference, start, LapLimits(), PROJECTION)):
            left -= 1
            end = "end" if step.end == "lap" else step.end
            yield ControlStep(episode, k, step.before, float(step.action[0]), float(step.action[1]), MANEUVER,
                              step.substeps, end)
            if left == 0:
                return


def excitation(cfg: PolicyDriverConfig, dt: float, rng: np.random.Generator) -> Excitation | None:
    """The excitation of the policy's commands, or None to drive deterministically."""
    return Excitation(cfg.noise, cfg.noise_time_s, dt, rng) if max(cfg.noise) > 0 else None


def _road(cfg: PolicyDriverConfig, arena_m: float, rng: np.random.Generator, attempts: int = 20) -> LapReference:
    """A road course placed at random inside the arena (a road width clear of its edge), drawn again while
    one does not fit, and its reference speed; the corridor that ends an episode is the road plus
    ``cfg.slack_m`` each side."""
    for _ in range(attempts):
        width = float(rng.uniform(*cfg.road_width_m))
        xy = course_centre(rng, width).xy[::TRACK_STEP]
        room = arena_m / 2 - width - np.abs(xy).max(axis=0)
        if (room >= 0).all():
            break
    else:
        raise ConfigError(f"the collection arena ({arena_m:g} m) holds none of {attempts} road courses; give "
                          f"driver.supervisor.arena_m ≥ {MIN_ARENA_M:g}")
    xy = xy + rng.uniform(-room, room)
    half = np.full(len(xy), width / 2 + cfg.slack_m)
    track = Track("policy-road", xy, half, half, closed=False, source="s2s collect --policy")
    limits = replace(PROFILES["race-envelope"], lateral_fraction=float(rng.uniform(*cfg.lateral_fraction)),
                     max_speed_mps=float(rng.uniform(*cfg.top_speed_mps)))
    return LapReference(track, speed_profile(track, limits))
