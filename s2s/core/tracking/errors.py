"""Tracking errors against a reference and the paper's multiplicative progress reward (§Reward):

    r_t = ΔP_t · Π_i exp(−β_i · e_{t,i}) − penalty · 1[failure] + bonus · 1[goal reached]

with ``e`` = cross-track, position, heading, speed, jerk and action-rate errors of s_{t+1} against the first
waypoint given at t, and ΔP_t the new progress along the reference as a fraction of its length (an episode that
tracks the whole reference collects at most 1). The position term is not among the paper's listed terms
("including …"): without it, PPO learned to trail its log by a few metres — nearly all the progress, no
risk, and it never arrives. The goal bonus (GPUDrive's goal reward) is off by default.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from s2s.core import conventions as cv
from s2s.core.config import Config, option


@dataclass(frozen=True)
class RewardWeights(Config):
    """β of each soft error (units make each product dimensionless) and the failure penalty."""

    cross_track: float = option(1.0, "β of the cross-track error, 1/m.", ge=0)
    position: float = option(0.3, "β of the position error to the waypoint (PTE, along-track lag or lead), 1/m.",
                             ge=0)
    heading: float = option(2.0, "β of the heading error, 1/rad.", ge=0)
    speed: float = option(0.3, "β of the speed error, s/m.", ge=0)
    jerk: float = option(0.02, "β of the longitudinal jerk, s³/m.", ge=0)
    action_rate: float = option(0.5, "β of the command change |Δτ| + |Δδ| between steps.", ge=0)
    failure: float = option(1.0, "Penalty on collision, off-road, divergence or a numerical fault.", ge=0)
    goal: float = option(0.0, "Bonus on ending within the goal radius of the log's last point (GPUDrive's goal "
                              "reward; the paper's reward has none).", ge=0)


def project_on_path(path_xy: torch.Tensor, path_s: torch.Tensor,
                    point: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Closest point of each row's polyline to ``point``.

    Args: ``path_xy [N, W, 2]`` (m), its arc length ``path_s [N, W]`` (m), ``point [N, 2]`` (m), one frame.
    Returns: arc length of the projection ``[N]`` (m) and the distance to it, the cross-track error ``[N]``.
    """
    a, b = path_xy[:, :-1], path_xy[:, 1:]
    ab = b - a
    length2 = (ab * ab).sum(-1).clamp_min(1e-9)
    t = (((point[:, None] - a) * ab).sum(-1) / length2).clamp(0.0, 1.0)
    nearest = a + t[..., None] * ab
    dist = torch.linalg.vector_norm(point[:, None] - nearest, dim=-1)
    best = dist.argmin(1, keepdim=True)
    s = path_s[:, :-1] + t * (path_s[:, 1:] - path_s[:, :-1])
    return s.gather(1, best).squeeze(1), dist.gather(1, best).squeeze(1)


def segment_reaches(p0: torch.Tensor, p1: torch.Tensor, goal: torch.Tensor, radius: float) -> torch.Tensor:
    """``[N]`` bool: the straight move p0 → p1 (``[N, 2]``, m) passes within ``radius`` of ``goal``.

    Checking the whole step, not only its end, matters at speed: 35 m/s covers 3.5 m per 0.1 s step.
    """
    d = p1 - p0
    t = (((goal - p0) * d).sum(-1) / (d * d).sum(-1).clamp_min(1e-9)).clamp(0.0, 1.0)
    return torch.linalg.vector_norm(p0 + t[:, None] * d - goal, dim=-1) <= radius


@dataclass
class StepErrors:
    """Per-row errors of one step, each ``[N]``: s_{t+1} against the first waypoint given at t."""

    cross_track: torch.Tensor  # m, to the reference path
    position: torch.Tensor  # m, to the waypoint itself (PTE)
    heading: torch.Tensor  # rad, absolute wrapped difference (HE)
    speed: torch.Tensor  # m/s, absolute difference (STE)
    jerk: torch.Tensor  # m/s³, change of longitudinal acceleration
    action_rate: torch.Tensor  # |Δτ| + |Δδ| of the normalised commands


def step_errors(state: torch.Tensor, waypoint: torch.Tensor, cross_track: torch.Tensor, accel: torch.Tensor,
                prev_accel: torch.Tensor, action: torch.Tensor, prev_action: torch.Tensor,
                dt: float) -> StepErrors:
    """Errors of ``state [N, 6]`` (conventions.STATE at t+1) against ``waypoint [N, 4]`` (REFERENCE, the
    first waypoint at t); ``accel``/``prev_accel [N]`` m/s², ``action``/``prev_action [N, 2]``."""
    speed = torch.linalg.vector_norm(state[:, cv.VX:cv.VY + 1], dim=-1)
    return StepErrors(
        cross_track=cross_track,
        position=torch.linalg.vector_norm(state[:, cv.POSITION] - waypoint[:, cv.REF_POSITION], dim=-1),
        heading=cv.wrap_angle(state[:, cv.YAW] - waypoint[:, cv.REF_YAW]).abs(),
        speed=(speed - waypoint[:, cv.REF_SPEED]).abs(),
        jerk=(accel - prev_accel).abs() / dt,
        action_rate=(action - prev_action).abs().sum(-1),
    )


def tracking_reward(progress: torch.Tensor, errors: StepErrors, failed: torch.Tensor, reached: torch.Tensor,
                    weights: RewardWeights) -> torch.Tensor:
    """``[N]`` reward from progress ``[N]`` (fraction of the reference), the step's errors, ``failed [N]``
    and ``reached [N]`` (the goal, without failing)."""
    exponent = (weights.cross_track * errors.cross_track + weights.position * errors.position
                + weights.heading * errors.heading
                + weights.speed * errors.speed + weights.jerk * errors.jerk
                + weights.action_rate * errors.action_rate)
    return progress * torch.exp(-exponent) - weights.failure * failed.to(progress.dtype) \
        + weights.goal * (reached & ~failed).to(progress.dtype)
