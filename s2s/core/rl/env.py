"""The batched learned-dynamics env: GPUDrive's role, with a distilled model as the transition.

``N = worlds × agents_per_world`` rows. Each world plays one scene; its rows are that scene's controlled
vehicles, stepped together by one batched model forward, while every other vehicle replays its log.
A row whose vehicle fails (collision, off-road, divergence, a numerical fault) is *terminated* and parked
until its world ends; a world ends when its scene runs out of steps (its live rows are *truncated*, and
those within the goal radius of their log's last point succeed) or when no live row is left, and then
every row of it restarts on a new scene. The
``active`` entry of the observation marks rows that drive a vehicle: parked and padding rows are not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from s2s.core import conventions as cv
from s2s.core.config import Config, option
from s2s.core.dynamics.base import MAX_SPEED_MPS, MAX_YAW_RATE, DynamicsModel
from s2s.core.dynamics.physics import no_slip_steer
from s2s.core.geometry import boxes_overlap, segment_boxes
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.surface import SurfaceSchedule
from s2s.core.tracking.actuation import SteeringEnvelope
from s2s.core.tracking.errors import RewardWeights, project_on_path, segment_reaches, step_errors, tracking_reward
from s2s.core.tracking.limits import MAX_LAG_S, MIN_LAG_M
from s2s.core.tracking.observation import ObservationSpec, ego_features, waypoint_features

OUTCOMES = ("success", "collision", "off_road", "diverged", "fault", "timeout")
PROJECTION_WINDOW = (-4, 8)  # log steps around the car's progress searched for the projection
WALL_FIELDS = 7  # a road-edge wall: its box (geometry.segment_boxes) and the radius of its circle


@dataclass(frozen=True)
class EnvSettings(Config):
    """The env's size and rules."""

    worlds: int = option(256, "Scenes played at once.", ge=1)
    agents_per_world: int = option(4, "Rows per world: controlled vehicles of one scene (more stay on their "
                                      "logs; fewer leave rows idle).", ge=1)
    first_step: int = option(10, "Log step where control starts; the log before it seeds the model history "
                                 "(WOMD logs 1.1 s of past).", ge=1)
    box_scale: float = option(0.7, "Vehicle boxes are shrunk by this for collision and off-road tests, as in "
                                   "GPUDrive.", gt=0, le=1)
    edge_half_thickness: float = option(0.1, "Road edges are walls this many metres to each side (GPUDrive: "
                                             "0.1).", ge=0)
    goal_radius: float = option(2.0, "Success: on the scene's last step the car passes within this many "
                                     "metres of the log's last point (GPUDrive's goal radius: 2.0).", gt=0)
    start_lateral_m: float = option(0.5, "Each vehicle starts up to this far (m, uniform ±) beside its log, ...",
                                    ge=0)
    start_heading_rad: float = option(0.03, "... and turned up to this much (rad, uniform ±) from it, so training "
                                            "covers the recovery every deployment starts with (evaluation: 0).",
                                      ge=0)
    max_cross_track: float = option(4.0, "Diverged beyond this many metres from the reference path.", gt=0)
    max_heading_error: float = option(math.pi / 2, "Diverged beyond this heading error, rad.", gt=0)
    max_lag_s: float = option(MAX_LAG_S, "Diverged when this many seconds (at the log's speed) behind the log ...",
                              gt=0)
    min_lag_m: float = option(MIN_LAG_M, "... and more than this many metres behind it (slow logs).", gt=0)
    steering_g: float = option(2.0, "Steering envelope: full-scale steering at speed is the angle of this many "
                                    "g of kinematic lateral acceleration (0 = full lock at every speed, the "
                                    "paper's interface; tracking.actuation).", ge=0, le=100)
    progress_slack: float = option(1.0, "Metres ahead of the reference that still earn progress.", ge=0)
    max_speed: float = option(MAX_SPEED_MPS, "Faster (m/s), or a non-finite state, is a numerical fault of the "
                                             "model.", gt=0)
    max_yaw_rate: float = option(MAX_YAW_RATE, "Faster yaw (rad/s) is a numerical fault too.", gt=0)
    sequential: bool = option(False, "Take scenes in order, each once (evaluation), not at random.")
    reward: RewardWeights = option(default_factory=RewardWeights, doc="Reward weights β and penalty.")

    @classmethod
    def of_policy(cls, info: dict[str, Any], source: str) -> EnvSettings:
        """The rules a policy bundle trained under, with the steering envelope it records (a bundle from
        before the envelope steers at full lock at every speed, as it did when it trained)."""
        settings = cls.from_dict(info.get("env", {}), source=source)
        return settings.replace(steering_g=SteeringEnvelope.from_bundle(info, source).lateral_g)


class LearnedDynamicsEnv(EnvBase):
    """torchrl env over a :class:`SceneBank` with ``model`` as the transition (see module docstring).

    Observation keys: ``ego [N, E]``, ``waypoints [N, K, 4]`` (tracking.observation), ``active [N, 1]``.
    Action ``[N, 2]`` (conventions.ACTION, in [-1, 1]).
    """

    def __init__(self, model: DynamicsModel, bank: SceneBank, settings: EnvSettings,
                 observation: ObservationSpec = ObservationSpec(), surface: SurfaceSchedule = SurfaceSchedule(),
                 device: torch.device | str = "cpu", seed: int = 0):
        n = settings.worlds * settings.agents_per_world
        super().__init__(device=device, batch_size=torch.Size([n]))
        self.model, self.bank, self.settings = model.to(self.device).eval(), bank, settings
        self.obs_spec, self.schedule = observation, surface
        self.dt = bank.dt
        self.horizon = model.spec.horizon
        vehicle = model.spec.vehicle
        self.envelope = SteeringEnvelope(settings.steering_g, vehicle.wheelbase_m, vehicle.max_steer_rad)
        self.rows, self.m = n, settings.agents_per_world
        self.row_world = torch.arange(n, device=self.device) // self.m
        self.generator = torch.Generator(device=self.device)
        self._make_specs()
        self._allocate()
        self._set_seed(seed)
        self.next_scene = 0  # sequential mode: the next scene to hand out
        self.finished: list[dict[str, torch.Tensor]] = []

    # --- torchrl plumbing ------------------------------------------------------------------------
    def _make_specs(self) -> None:
        n, spec = self.rows, self.obs_spec
        self.observation_spec = Composite(
            ego=Unbounded(shape=(n, spec.ego_dim), device=self.device),
            waypoints=Unbounded(shape=(n, spec.waypoints, 4), device=self.device),
            active=Binary(n=1, shape=(n, 1), device=self.device, dtype=torch.bool),
            shape=(n,), device=self.device)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(n, 2), device=self.device)
        self.reward_spec = Unbounded(shape=(n, 1), device=self.device)
        flag = lambda: Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n,), device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        self.generator.manual_seed(0 if seed is None else int(seed))

    def _allocate(self) -> None:
        n, w, dev = self.rows, self.settings.worlds, self.device
        z = lambda *shape, dtype=torch.float32: torch.zeros(*shape, device=dev, dtype=dtype)  # noqa: E731
        self.scene, self.agent = z(w, dtype=torch.long), z(n, dtype=torch.long)
        self.clock = z(w, dtype=torch.long)
        self.world_done = torch.ones(w, device=dev, dtype=torch.bool)
        self.active = z(n, dtype=torch.bool)  # drives a vehicle now
        self.holds = z(n, dtype=torch.bool)  # was given a vehicle when its world started (live or parked)
        self.state, self.history = z(n, 6), z(n, self.horizon, len(cv.HISTORY))
        self.prev_action, self.prev_accel = z(n, 2), z(n)
        self.best_s, self.surface = z(n), z(n, dtype=torch.long)
        self.walls = z(n, self.bank.edges.shape[2], WALL_FIELDS)  # the row's road edges as boxes (_wall_boxes)
        self.sums = {k: z(n) for k in ("cross_track", "position", "heading", "speed", "steps", "reward")}

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        if tensordict is None or "_reset" not in tensordict.keys():
            self._start_worlds(torch.arange(self.settings.worlds, device=self.device))
        else:
            rows = tensordict["_reset"].reshape(self.rows)
            ended = torch.zeros_like(self.world_done).index_fill_(0, self.row_world[rows], True) & self.world_done
            self.active &= ~rows  # rows of running worlds wait, parked, for their world to end
            if ended.any():
                self._start_worlds(ended.nonzero().squeeze(1))
        return self._observation()

    def _step(self, tensordict: TensorDict) -> TensorDict:
        speed0 = torch.linalg.vector_norm(self.state[:, cv.VX:cv.VY + 1], dim=-1)
        action = self.envelope.command(tensordict["action"], speed0)
        s = self.settings
        b, a, t = self.scene[self.row_world], self.agent, self.clock[self.row_world]
        conditional = self.surface if self.model.conditional else None
        with torch.no_grad():
            delta = self.model(self.history, action, conditional)
        state = cv.apply_body_delta(self.state, delta)
        fault = ~torch.isfinite(state).all(-1) | (state[:, cv.VX:cv.VY + 1].abs() > s.max_speed).any(-1) \
            | (state[:, cv.YAW_RATE].abs() > s.max_yaw_rate)
        state = torch.where(fault[:, None], self.state, state)  # keep NaN out of observations and values
        delta = torch.where(fault[:, None], torch.zeros_like(delta), delta)

        t1 = t + 1
        waypoint = self.bank.traj[b, a, t1]
        s_proj, cross_track = self._projection(b, a, state[:, cv.POSITION])
        speed1 = torch.linalg.vector_norm(state[:, cv.VX:cv.VY + 1], dim=-1)
        accel = (speed1 - speed0) / self.dt
        errors = step_errors(state, waypoint, cross_track, accel, self.prev_accel, action, self.prev_action, self.dt)
        collided = self._collisions(state, t1)
        off_road = self._off_road(state)
        lag = self.bank.path_s[b, a, t1] - torch.maximum(self.best_s, s_proj)
        too_far_behind = lag > torch.clamp_min(s.max_lag_s * waypoint[:, cv.REF_SPEED], s.min_lag_m)
        diverged = (cross_track > s.max_cross_track) | (errors.heading > s.max_heading_error) | too_far_behind
        # Success is judged when the scene ends, against where the log ends: a goal that ended the episode
        # on first reach would pay a car for racing ahead of its log (the bonus comes sooner, less discounted).
        last = self.bank.steps[b] - 1
        at_end = t1 >= last
        goal = self.bank.traj[b, a, last, cv.REF_POSITION]
        reached = at_end & segment_reaches(self.state[:, cv.POSITION], state[:, cv.POSITION], goal,
                                           s.goal_radius) & self.active
        terminated = failed = (collided | off_road | diverged | fault) & self.active

        credit = torch.minimum(s_proj, self.bank.path_s[b, a, t1] + s.progress_slack)
        # Reaching the goal completes the reference: the last goal-radius metres count as driven.
        credit = torch.where(reached, self.bank.path_s[b, a, self.bank.steps[b] - 1], credit)
        progress = (credit - self.best_s).clamp_min(0.0) / self._reference_length(b, a)
        self.best_s = torch.maximum(self.best_s, credit)
        reward = tracking_reward(progress, errors, failed, reached, s.reward) * self.active

        self._accumulate(errors, reward)
        self.clock += 1
        live = self.active & ~terminated
        no_live = torch.zeros(self.settings.worlds, device=self.device).index_add_(0, self.row_world, live.float()) == 0
        self.world_done = (self.clock >= self.bank.steps[self.scene] - 1) | no_live
        truncated = self.world_done[self.row_world] & ~terminated
        outcome = {"success": reached & ~failed, "collision": collided, "off_road": off_road & ~collided,
                   "diverged": diverged & ~collided & ~off_road, "fault": fault,
                   "timeout": truncated & ~reached}
        self._record_finished(terminated | (truncated & self.active), outcome, state, b, a, t1)

        self.history = cv.push_history(self.history, delta, state[:, cv.BODY_VELOCITY], action)
        self.state, self.prev_action, self.prev_accel = state, action, accel
        self.surface = self.schedule.advance(self.surface, t1.float() * self.dt, self.dt, self.generator)
        out = self._observation()
        out.update({"reward": reward[:, None], "terminated": terminated[:, None], "truncated": truncated[:, None],
                    "done": (terminated | truncated)[:, None]})
        return out

    # --- worlds ----------------------------------------------------------------------------------
    def _start_worlds(self, worlds: torch.Tensor) -> None:
        """Put new scenes into ``worlds`` and their controlled vehicles at the first control step."""
        bank, s = self.bank, self.settings
        scenes = self._pick_scenes(len(worlds))
        self.scene[worlds], self.clock[worlds] = scenes, s.first_step
        self.world_done[worlds] = False
        # Up to M controlled agents per world: at random when training, the first M when evaluating.
        score = torch.rand(len(worlds), bank.max_agents, generator=self.generator, device=self.device)
        if s.sequential:
            score = -torch.arange(bank.max_agents, device=self.device, dtype=torch.float32).expand_as(score).clone()
        score = score.masked_fill(~bank.controlled[scenes] | ~self._fresh[:, None], -math.inf)
        m = min(self.m, bank.max_agents)
        top, agents = score.topk(m, dim=1)
        rows = (worlds[:, None] * self.m + torch.arange(m, device=self.device)).reshape(-1)
        padding = (worlds[:, None] * self.m + torch.arange(m, self.m, device=self.device)).reshape(-1)
        self.agent[rows], self.holds[rows] = agents.reshape(-1), torch.isfinite(top).reshape(-1)
        self.agent[padding], self.holds[padding] = 0, False
        self.active[rows], self.active[padding] = self.holds[rows], False
        every = (worlds[:, None] * self.m + torch.arange(self.m, device=self.device)).reshape(-1)
        self._seed_rows(every)

    def _pick_scenes(self, count: int) -> torch.Tensor:
        """Scene per new world; sets ``_fresh``: False for worlds left idle once a sequential pass is over."""
        if not self.settings.sequential:
            self._fresh = torch.ones(count, dtype=torch.bool, device=self.device)
            return torch.randint(self.bank.scenes, (count,), generator=self.generator, device=self.device)
        picks = torch.arange(self.next_scene, self.next_scene + count, device=self.device)
        self.next_scene += count
        self._fresh = picks < self.bank.scenes
        return picks.clamp_max(self.bank.scenes - 1)

    @property
    def exhausted(self) -> bool:
        """Sequential mode: every scene has been handed out and every vehicle episode has ended."""
        return self.next_scene >= self.bank.scenes and not bool(self.active.any())

    def _seed_rows(self, rows: torch.Tensor) -> None:
        """State at the first control step and the model history from the log before it."""
        b, a, t0 = self.scene[self.row_world[rows]], self.agent[rows], self.settings.first_step
        steps = (t0 - self.horizon + 1 + torch.arange(self.horizon, device=self.device)).clamp(1, None)
        log = self.log_states(b[:, None].expand(-1, self.horizon), a[:, None].expand(-1, self.horizon),
                              steps[None].expand(len(rows), -1))
        prev = self.log_states(b[:, None].expand(-1, self.horizon), a[:, None].expand(-1, self.horizon),
                               (steps - 1)[None].expand(len(rows), -1))
        deltas = cv.body_delta(prev, log)
        steer = self._steer_from_yaw_rate(log[..., cv.VX], log[..., cv.YAW_RATE])
        # The commands that produced the log are unknown: no throttle, the steering its turn rate implies.
        actions = torch.stack([torch.zeros_like(steer), steer], -1)
        self.history[rows] = torch.cat([deltas, log[..., cv.BODY_VELOCITY], actions], -1)
        self.state[rows] = self._perturbed(log[:, -1])
        self.prev_action[rows] = actions[:, -1]
        self.prev_accel[rows] = 0.0
        self.best_s[rows] = self.bank.path_s[b, a, t0]
        self.walls[rows] = self._wall_boxes(b, a)
        self.surface[rows] = self.schedule.initial(torch.full((len(rows),), t0 * self.dt,
                                                                      device=self.device), self.generator)
        for v in self.sums.values():
            v[rows] = 0.0

    def _perturbed(self, state: torch.Tensor) -> torch.Tensor:
        """Start states ``[R, 6]`` (conventions.STATE) moved sideways and turned by the seeded start draws.
        The body-frame model history stays the log's: neither move changes it."""
        s, n = self.settings, len(state)
        if not (s.start_lateral_m or s.start_heading_rad):
            return state  # no draws: the random stream (scenes, surfaces) stays that of an env without offsets
        draw = lambda scale: scale * (2 * torch.rand(n, generator=self.generator, device=self.device) - 1)  # noqa: E731
        offset, turn = draw(s.start_lateral_m), draw(s.start_heading_rad)
        yaw = state[:, cv.YAW]
        moved = state.clone()
        moved[:, cv.X] -= offset * torch.sin(yaw)
        moved[:, cv.Y] += offset * torch.cos(yaw)
        moved[:, cv.YAW] = cv.wrap_angle(yaw + turn)
        return moved

    def log_states(self, b: torch.Tensor, a: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """conventions.STATE ``[..., 6]`` of logged vehicles at steps ``t``: the log's pose, its speed as
        vx, no side slip, and the yaw rate of a central difference of the logged heading."""
        ref = self.bank.traj[b, a, t]
        last = self.bank.steps[b] - 1
        before = self.bank.traj[b, a, (t - 1).clamp_min(0), cv.REF_YAW]
        after = self.bank.traj[b, a, torch.minimum(t + 1, last), cv.REF_YAW]
        span = (torch.minimum(t + 1, last) - (t - 1).clamp_min(0)).clamp_min(1).float() * self.dt
        yaw_rate = cv.wrap_angle(after - before) / span
        return torch.stack([ref[..., cv.REF_X], ref[..., cv.REF_Y], ref[..., cv.REF_YAW], ref[..., cv.REF_SPEED],
                            torch.zeros_like(yaw_rate), yaw_rate], -1)

    def _steer_from_yaw_rate(self, speed: torch.Tensor, yaw_rate: torch.Tensor) -> torch.Tensor:
        """Normalised command of the no-slip road-wheel angle that turns at ``yaw_rate``."""
        veh = self.model.spec.vehicle
        angle = no_slip_steer(speed, yaw_rate, veh.cg_to_rear_m, veh.wheelbase_m, veh.max_steer_rad)
        return angle / veh.max_steer_rad

    # --- measurements ----------------------------------------------------------------------------
    def _projection(self, b: torch.Tensor, a: torch.Tensor, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Arc length and cross-track error of ``xy`` on the row's logged path, searched around where the car
        has got to along it (not where the clock is), so falling behind the log is not cross-track error."""
        path_s = self.bank.path_s[b, a]
        here = torch.searchsorted(path_s, self.best_s[:, None]).squeeze(1)
        lo, hi = PROJECTION_WINDOW
        window = (here[:, None] + torch.arange(lo, hi + 1, device=self.device)).clamp(0, None)
        window = torch.minimum(window, (self.bank.steps[b] - 1)[:, None])
        bb, aa = b[:, None].expand_as(window), a[:, None].expand_as(window)
        return project_on_path(self.bank.traj[bb, aa, window][..., cv.REF_POSITION], path_s.gather(1, window), xy)

    def _reference_length(self, b: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        total = self.bank.path_s[b, a, self.bank.steps[b] - 1] - self.bank.path_s[b, a, self.settings.first_step]
        return total.clamp_min(1.0)

    def _boxes(self, xy: torch.Tensor, yaw: torch.Tensor, size: torch.Tensor) -> tuple:
        half = size * (0.5 * self.settings.box_scale)
        return xy[..., 0], xy[..., 1], yaw.cos(), yaw.sin(), half[..., 0], half[..., 1]

    def _collisions(self, state: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``[N]`` bool: each live row's box overlaps another vehicle of its world at step ``t``.

        Others are the world's live controlled vehicles where the model put them, and the uncontrolled
        ones where their logs are; parked vehicles have left the scene, as in GPUDrive.
        """
        w, m, bank, scene = self.settings.worlds, self.m, self.bank, self.scene
        t_w = t.view(w, m)[:, 0]
        index = t_w[:, None, None, None].expand(-1, bank.max_agents, 1, 4)
        poses = bank.traj[scene].gather(2, index).squeeze(2).clone()  # [W, A, 4] logged at t
        valid = bank.valid[scene].gather(2, index[..., 0]).squeeze(2)  # [W, A]
        held = self._agent_mask(self.holds)
        driven = self._agent_mask(self.active)
        poses[self.row_world[self.active], self.agent[self.active], :cv.YAW + 1] = state[self.active, :cv.YAW + 1]
        present = (valid & ~held) | driven
        mine = self._boxes(state[:, cv.POSITION].view(w, m, 1, 2), state[:, cv.YAW].view(w, m, 1),
                           self._row_size().view(w, m, 1, 2))
        others = self._boxes(poses[:, None, :, cv.POSITION], poses[:, None, :, cv.YAW], bank.size[scene][:, None])
        itself = torch.arange(bank.max_agents, device=self.device)[None, None] == self.agent.view(w, m, 1)
        hit = boxes_overlap(mine, others) & present[:, None] & ~itself  # [W, M, A]
        return hit.any(-1).view(-1) & self.active

    def _agent_mask(self, rows: torch.Tensor) -> torch.Tensor:
        """``[W, A]`` bool: agents held by the rows flagged in ``rows [N]``."""
        mask = torch.zeros(self.settings.worlds, self.bank.max_agents, dtype=torch.bool, device=self.device)
        mask[self.row_world[rows], self.agent[rows]] = True
        return mask

    def _row_size(self) -> torch.Tensor:
        return self.bank.size[self.scene[self.row_world], self.agent]

    def _wall_boxes(self, b: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``[R, S, WALL_FIELDS]``: the road-edge segments near each row's log as boxes (geometry.segment_boxes
        fields, m), then the radius of the circle around each; built once when the row gets its vehicle."""
        walls = segment_boxes(self.bank.edges[b, a], self.settings.edge_half_thickness)
        return torch.stack([*walls, torch.hypot(walls[4], walls[5])], -1)

    def _off_road(self, state: torch.Tensor) -> torch.Tensor:
        """``[N]`` bool: the row's box overlaps one of the road-edge walls near its log.

        Two boxes can only overlap where the circles around them do, and a car is near a handful of the
        ~100 walls it carries: the exact separating-axis test runs on those pairs alone.
        """
        car = self._boxes(state[:, cv.POSITION], state[:, cv.YAW], self._row_size())  # each [N]
        walls = self.walls.unbind(-1)
        reach = torch.hypot(car[4], car[5])[:, None] + walls[-1]
        near = (walls[0] - car[0][:, None]) ** 2 + (walls[1] - car[1][:, None]) ** 2 <= reach**2  # [N, S]
        rows, segments = near.nonzero(as_tuple=True)
        touching = boxes_overlap(tuple(c[rows] for c in car), tuple(w[rows, segments] for w in walls[:-1]))
        off_road = torch.zeros_like(self.active)
        off_road[rows[touching]] = True
        return off_road

    # --- episode statistics ----------------------------------------------------------------------
    def _accumulate(self, errors, reward: torch.Tensor) -> None:  # noqa: ANN001
        live = self.active.float()
        for key in ("cross_track", "position", "heading", "speed"):
            self.sums[key] += getattr(errors, key) * live
        self.sums["steps"] += live
        self.sums["reward"] += reward

    def _record_finished(self, ended: torch.Tensor, outcome: dict[str, torch.Tensor], state: torch.Tensor,
                         b: torch.Tensor, a: torch.Tensor, t: torch.Tensor) -> None:
        ended = ended & self.active
        if not ended.any():
            return
        steps = self.sums["steps"][ended].clamp_min(1.0)
        log_xy = self.bank.traj[b, a, t][ended][:, cv.REF_POSITION]
        final = torch.linalg.vector_norm(state[ended][:, cv.POSITION] - log_xy, dim=-1)
        record = {f"{k}": self.sums[k][ended] / steps for k in ("cross_track", "position", "heading", "speed")}
        record.update({k: v[ended].float() for k, v in outcome.items()})
        record.update(final_displacement=final, steps=steps, reward=self.sums["reward"][ended],
                      scene=self.scene[self.row_world][ended].float(), agent=self.agent[ended].float())
        self.finished.append(record)

    def pop_finished(self) -> dict[str, torch.Tensor]:
        """Per-episode records since the last call (one entry per finished vehicle episode)."""
        if not self.finished:
            return {}
        out = {k: torch.cat([r[k] for r in self.finished]) for k in self.finished[0]}
        self.finished = []
        return out

    # --- observation -----------------------------------------------------------------------------
    def _observation(self) -> TensorDict:
        spec = self.obs_spec
        b, a, t = self.scene[self.row_world], self.agent, self.clock[self.row_world]
        steps = (t[:, None] + 1 + torch.arange(spec.waypoints, device=self.device))
        steps = torch.minimum(steps, torch.tensor(self.bank.traj.shape[2] - 1, device=self.device))
        reference = self.bank.traj[b[:, None].expand_as(steps), a[:, None].expand_as(steps), steps]
        speed = torch.linalg.vector_norm(self.state[:, cv.VX:cv.VY + 1], dim=-1)
        ego = ego_features(spec, self.state[:, cv.BODY_VELOCITY], self._row_size(), self.surface, self.prev_action)
        return TensorDict({"ego": ego, "waypoints": waypoint_features(self.state[:, :cv.YAW + 1], speed, reference),
                           "active": self.active[:, None].clone()}, batch_size=self.batch_size, device=self.device)
