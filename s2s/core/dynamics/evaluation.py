"""Open-loop evaluation: single-step displacement error and 10-step autoregressive rollouts driven by the
logged actions, for a model and for the constant-velocity baseline."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from s2s.core import conventions as cv
from s2s.core.dynamics.base import DynamicsModel
from s2s.core.dynamics.windows import Windows

Predictor = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
ROLLOUT = 10  # steps of the open-loop rollout: ADE@10 / FDE@10


def constant_velocity(dt: float) -> Predictor:
    """Baseline: the body-frame velocities (vx, vy, ω) of the current step held for ``dt`` — an arc of
    constant turn rate, integrated exactly (a straight chord would be an easier baseline to beat)."""

    def predict(history: torch.Tensor, action: torch.Tensor, surface: torch.Tensor) -> torch.Tensor:
        vx, vy, w = history[:, -1, cv.HISTORY_VELOCITY].unbind(-1)
        theta = w * dt
        small = theta.abs() < 1e-6
        safe = torch.where(small, torch.ones_like(theta), theta)
        s = torch.where(small, 1 - theta**2 / 6, torch.sin(safe) / safe)  # sin θ / θ
        c = torch.where(small, theta / 2, (1 - torch.cos(safe)) / safe)  # (1 − cos θ) / θ
        zero = torch.zeros_like(vx)
        return torch.stack([(vx * s - vy * c) * dt, (vx * c + vy * s) * dt, theta, zero, zero, zero], dim=-1)

    return predict


def model_predictor(model) -> Predictor:  # noqa: ANN001
    def predict(history, action, surface):
        return model(history, action, surface if model.conditional else None)
    return predict


@torch.no_grad()
def open_loop(predict: Predictor, windows: Windows, horizon: int = 10, batch: int = 2048,
              device: torch.device = torch.device("cpu")) -> dict[str, float]:
    """``ssde_m``, ``ade{horizon}_m``, ``fde{horizon}_m`` over the windows (positions in metres), and
    ``by_step_m``: the mean position error after 1 … ``horizon`` steps (a list).

    Each rollout starts from the logged state and history at the window's end t, feeds the logged actions
    a_t … a_{t+horizon-1}, and integrates the predicted deltas; errors compare predicted and logged
    positions at t+1 … t+horizon. Windows must have ``horizon`` logged steps after them.
    """
    if len(windows) == 0:
        return {"ssde_m": float("nan"), f"ade{horizon}_m": float("nan"), f"fde{horizon}_m": float("nan"),
                "by_step_m": [float("nan")] * horizon, "windows": 0}
    ssde, ade, fde, by_step = [], [], [], []
    steps = windows.steps
    for i in range(0, len(windows), batch):
        ends = windows.ends[i:i + batch]
        history, _, _, _ = windows.gather(ends)
        hist = torch.as_tensor(history, dtype=torch.float32, device=device)
        state = torch.as_tensor(steps.state[ends], dtype=torch.float64, device=device)
        errors = []
        for j in range(horizon):
            action = torch.as_tensor(steps.action[ends + j], dtype=torch.float32, device=device)
            surface = torch.as_tensor(steps.surface[ends + j], dtype=torch.long, device=device)
            delta = predict(hist, action, surface)
            state = cv.apply_body_delta(state, delta.double())
            truth = torch.as_tensor(steps.state[ends + j + 1, cv.POSITION], dtype=torch.float64, device=device)
            errors.append(torch.linalg.norm(state[:, cv.POSITION] - truth, dim=-1))
            hist = cv.push_history(hist, delta, state[:, cv.BODY_VELOCITY].float(), action)
        err = torch.stack(errors, dim=1)
        ssde.append(err[:, 0])
        ade.append(err.mean(1))
        fde.append(err[:, -1])
        by_step.append(err)
    cat = lambda xs: float(torch.cat(xs).mean())  # noqa: E731
    return {"ssde_m": cat(ssde), f"ade{horizon}_m": cat(ade), f"fde{horizon}_m": cat(fde),
            "by_step_m": torch.cat(by_step).mean(0).tolist(), "windows": int(len(windows))}


def sample_windows(windows: Windows, cap: int, seed: int) -> Windows:
    """At most ``cap`` windows, chosen with ``seed`` (evaluation cost stays bounded on big datasets)."""
    if len(windows) <= cap:
        return windows
    keep = np.zeros(len(windows), dtype=bool)
    keep[np.random.default_rng(seed).choice(len(windows), cap, replace=False)] = True
    return windows.subset(keep)


@torch.no_grad()
def straight_line_drift(predict: Predictor, horizon: int, dt: float, speed_mps: float = 20.0,
                        seconds: float = 3.0, device: torch.device = torch.device("cpu")) -> float:
    """Lateral offset (m, > 0 to the left) after ``seconds`` of driving from straight-ahead motion at
    ``speed_mps`` with the wheel held straight (δ = 0, a light throttle), on asphalt, rolled out with the
    model's own predictions. The car is symmetric, so a faithful model stays on the line; a model that drifts
    teaches its policies an asymmetry the car does not have (docs/distill.md)."""
    history = torch.zeros(1, horizon, len(cv.HISTORY), device=device)
    history[0, :, cv.HISTORY.index("dx_b")] = speed_mps * dt
    history[0, :, cv.HISTORY.index("vx")] = speed_mps
    action = torch.tensor([[0.1, 0.0]], device=device)  # τ, δ (conventions.ACTION)
    surface = torch.tensor([cv.ASPHALT], device=device)
    pose = np.zeros(3)  # x, y, yaw in the frame of the start
    for _ in range(int(round(seconds / dt))):
        delta = predict(history, action, surface)[0]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        dx, dy = float(delta[cv.X]), float(delta[cv.Y])
        pose += (c * dx - s * dy, s * dx + c * dy, float(delta[cv.YAW]))
        velocity = history[0, -1, cv.HISTORY_VELOCITY] + delta[cv.BODY_VELOCITY]
        history = cv.push_history(history, delta[None], velocity[None], action)
    return float(pose[1])


def held_out_errors(model: DynamicsModel, windows: Windows, episodes: np.ndarray, dt: float, cap: int, seed: int,
                    device: torch.device = torch.device("cpu")) -> tuple[dict[str, float], dict[str, dict]]:
    """The open-loop metrics of ``model`` and of constant velocity on the windows of ``episodes`` whose whole
    history and rollout lie on asphalt — for a conditional model also those wholly on ice, and those in
    which the surface changes — at most ``cap`` per group drawn with ``seed``: ``{ssde_m, ade10_m, fde10_m,
    cv_*, eval_windows}``, prefixed ``ice_`` / ``transition_`` for the other groups, and per group the mean
    error after each rollout step (``{group: {"model": […], "constant_velocity": […]}}``, what
    ``open_loop.json`` holds)."""
    windows = windows.with_rollout(ROLLOUT)
    held_out = windows.in_episodes(episodes)
    asphalt, ice = windows.on_surface(cv.ASPHALT, rollout=ROLLOUT), windows.on_surface(cv.ICE, rollout=ROLLOUT)
    groups = [("asphalt", asphalt)]
    if model.conditional:  # and the windows in which the surface changes: entering or leaving a patch
        groups += [("ice", ice), ("transition", ~asphalt & ~ice)]
    metrics: dict[str, float] = {}
    by_step: dict[str, dict[str, list[float]]] = {}
    for name, mask in groups:
        subset = sample_windows(windows.subset(held_out & mask), cap, seed)
        ours = open_loop(model_predictor(model), subset, ROLLOUT, device=device)
        baseline = open_loop(constant_velocity(dt), subset, ROLLOUT, device=device)
        prefix = "" if name == "asphalt" else f"{name}_"
        by_step[name] = {"model": ours.pop("by_step_m"), "constant_velocity": baseline.pop("by_step_m")}
        metrics.update({f"{prefix}{k}": v for k, v in ours.items() if k != "windows"})
        metrics.update({f"{prefix}cv_{k}": v for k, v in baseline.items() if k != "windows"})
        metrics[f"{prefix}eval_windows"] = ours["windows"]
    return metrics, by_step
