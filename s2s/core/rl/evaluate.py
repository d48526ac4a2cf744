"""Closed-loop evaluation inside the learned env: every scene once, the policy's deterministic action."""

from __future__ import annotations

import time

import torch

from s2s.core.dynamics.base import DynamicsModel
from s2s.core.policy.network import ActorCritic
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.env import EnvSettings, LearnedDynamicsEnv
from s2s.core.rl.surface import SurfaceSchedule
from s2s.core.tracking.observation import ObservationSpec

MAX_WORLDS = 256


def evaluate_in_env(net: ActorCritic, model: DynamicsModel, bank: SceneBank, settings: EnvSettings,
                    observation: ObservationSpec, surface: SurfaceSchedule,
                    device: torch.device) -> dict[str, torch.Tensor]:
    """Drive every controllable vehicle of every scene once; per-episode records (see ``env.pop_finished``).

    All controllable vehicles of a scene are driven together (one world per scene), so they can collide
    with each other as well as with the logged traffic. Every vehicle starts exactly on its log, as in the
    paper's mini-val evaluation.
    """
    settings = settings.replace(worlds=min(bank.scenes, MAX_WORLDS), agents_per_world=bank.max_controlled,
                                sequential=True, start_lateral_m=0.0, start_heading_rad=0.0)
    env = LearnedDynamicsEnv(model, bank, settings, observation, surface, device=device)
    net = net.to(device).eval()
    td = env.reset()
    limit = (bank.scenes // settings.worlds + 2) * int(bank.steps.max())
    with torch.no_grad():
        for _ in range(limit):
            if env.exhausted:
                break
            td["action"] = net.act(td["ego"], td["waypoints"])
            _, td = env.step_and_maybe_reset(td)
    return env.pop_finished()


def rollout_throughput(net: ActorCritic, model: DynamicsModel, bank: SceneBank, settings: EnvSettings,
                       observation: ObservationSpec, surface: SurfaceSchedule, device: torch.device,
                       steps: int, warmup: int = 4) -> dict[str, float]:
    """Env rows stepped per second with ``net`` choosing every action (env + dynamics + policy forward),
    timed over ``steps`` batched steps after ``warmup`` untimed ones. Finished rows reset as in training.

    Returns ``{"sps", "rows", "steps", "seconds"}``; ``sps`` counts rows (worlds × agents per world).
    """
    env = LearnedDynamicsEnv(model, bank, settings, observation, surface, device=device)
    net = net.to(device).eval()
    td = env.reset()
    with torch.no_grad():
        for i in range(warmup + steps):
            if i == warmup:
                _synchronize(device)
                began = time.perf_counter()
            td["action"] = net.act(td["ego"], td["waypoints"])
            _, td = env.step_and_maybe_reset(td)
    _synchronize(device)
    seconds = time.perf_counter() - began
    return {"sps": env.rows * steps / seconds, "rows": env.rows, "steps": steps, "seconds": seconds}


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
