"""The physics-based families: a kinematic single track with learned actuation, and the Deep Dynamics
Model (a dynamic single track whose parameters a GRU estimates, bounded by a Physics Guard)."""

from __future__ import annotations

import math

import torch
from torch import nn

from s2s.core import conventions as cv
from s2s.core.dynamics.base import G, DynamicsModel, ModelSpec, current_velocity, delta_from_motion, mlp

KINEMATIC_SUBSTEPS = 5
DYNAMIC_SUBSTEPS = 6  # RK4 at 1/60 s: stable over the whole guard box above the 2 m/s slip floor
SLIP_SPEED_FLOOR = 2.0  # m/s in the slip angles
BLEND = (1.0, 4.0)  # m/s: kinematic below the first, dynamic above the second, linear between
PREV_STEER = cv.HISTORY.index("prev_delta")  # the last command's steering, in a history row


def kinematic_step(v: torch.Tensor, steer: torch.Tensor, accel: torch.Tensor, l_r: float | torch.Tensor,
                   wheelbase: float, dt: float, steer_rate: torch.Tensor | None = None,
                   substeps: int = KINEMATIC_SUBSTEPS) -> tuple[torch.Tensor, ...]:
    """Integrate the kinematic single track at the CG for ``dt`` from pose 0 (body frame at t).

    Args: speed ``v``, road-wheel angle ``steer`` (rad), acceleration ``accel`` (m/s²), optional
    ``steer_rate`` (rad/s), each ``[B]``.
    Returns: ``dx, dy, dyaw, vx1, vy1, w1`` — displacement and heading change in the body frame at t,
    and the kinematic velocities at t+dt (no slip: vy and ω follow from the steering).
    """
    x = torch.zeros_like(v)
    y = torch.zeros_like(v)
    yaw = torch.zeros_like(v)
    h = dt / substeps
    limit = math.radians(60)
    for _ in range(substeps):
        beta = torch.atan(l_r / wheelbase * torch.tan(steer))
        yaw_rate = v * torch.cos(beta) * torch.tan(steer) / wheelbase
        heading = yaw + 0.5 * yaw_rate * h + beta  # midpoint heading: second-order in h
        x = x + v * torch.cos(heading) * h
        y = y + v * torch.sin(heading) * h
        yaw = yaw + yaw_rate * h
        v = (v + accel * h).clamp_min(0.0)  # no reverse gear: braking stops the car
        if steer_rate is not None:
            steer = (steer + steer_rate * h).clamp(-limit, limit)
    beta = torch.atan(l_r / wheelbase * torch.tan(steer))
    return x, y, yaw, v * torch.cos(beta), v * torch.sin(beta), v * torch.cos(beta) * torch.tan(steer) / wheelbase


def no_slip_steer(v: torch.Tensor, yaw_rate: torch.Tensor, l_r: float | torch.Tensor, wheelbase: float,
                  limit: float) -> torch.Tensor:
    """The road-wheel angle (rad) under which the kinematic single track turns at ``yaw_rate``.

    From ω = v·cos β·tan δ / L with tan β = (l_r/L)·tan δ: tan δ = (ωL/v) / sqrt(1 − (ω·l_r/v)²).
    """
    v = v.clamp_min(1.0)
    ratio = (yaw_rate * l_r / v).clamp(-0.95, 0.95)
    return torch.atan(yaw_rate * wheelbase / v / torch.sqrt(1 - ratio**2)).clamp(-limit, limit)


class KinematicBicycle(DynamicsModel):
    """Kinematic single track (no slip) with learned actuation: an MLP maps (τ, v) to the longitudinal
    acceleration, and the steering is a first-order actuator towards an effective road-wheel angle.

    The effective angle is the one a no-slip car would need to turn as the real car does: the command times
    a learned gain of speed and throttle/brake (understeer, and the friction circle: under full braking the
    PyBullet car's front tyres have no lateral grip left and it barely turns), saturated smoothly where the
    lateral acceleration reaches a learned grip limit. It is monotonic in the command by construction: an
    unconstrained MLP of (δ, angle, v) fitted to those brake-and-steer samples turned the car the *wrong
    way* under large commands above 15 m/s, and PPO learned not to turn at speed. The angle at t is the one
    that explains the current yaw rate.

    The body sideslip is the kinematic one, ``tan β = (l/L)·tan δ``, with ``l`` learned as a function of speed
    instead of fixed at the CG-to-rear-axle distance: a real car's sideslip turns from into the corner to
    out of it as speed rises. With ``l`` fixed, the fit could only match the measured lateral velocity by
    steering less, and settled at a tenth of the car's steady-state yaw response at 25 m/s.

    The command reaches the gain through the car's steering actuator: a road wheel that moves towards
    δ·δ_max at a learned rate (guarded as DDM's; the fit finds 1.3 rad/s, the PyBullet car has 1.0), its angle
    at t replayed from the history's commands — without it, a command flipping every step turned the model as
    far as a held one."""

    MAX_STEER_RATE = 2.0  # rad/s of effective angle
    WHEEL_RATE_RANGE = (0.3, 3.0)  # rad/s of road-wheel angle, DDM's steer_rate guard
    # A guard, as DDM's: time constants of 33–200 ms. Unbounded, the fit froze the steering above 25 m/s
    # (the data's fast, small corrections at speed say little about the response), which the car does not do;
    # with a 500 ms bound it sat there above 20 m/s, while the car's yaw rate reaches 63 % of a steering step
    # in 0.1–0.2 s at 10–30 m/s (scripts/step_steer.py), and its policies spun the car at the first metres.
    RESPONSE_RANGE = (5.0, 30.0)  # 1/s

    def __init__(self, spec: ModelSpec):
        super().__init__(spec)
        self.accel = mlp([2, spec.hidden, spec.hidden, 1])  # (τ, v/20) → a / 10 m/s²
        self.steer_gain = mlp([2, spec.hidden, 1])  # (v/20, τ) → logit of the command's gain on the angle
        self.grip_raw = nn.Parameter(torch.tensor(math.log(math.expm1(8.0))))  # softplus⁻¹ of 8 m/s²
        self.shape_raw = nn.Parameter(torch.tensor(0.0))  # → the saturation curve's shape C in (1, 1.9)
        # v/20 → the yaw response's rate (1/s) inside RESPONSE_RANGE: the car's yaw lags its steering
        self.response = mlp([1, spec.hidden, 1])
        self.sideslip = mlp([1, spec.hidden, 1])  # v/20 → correction of l/L, the sideslip's lever ratio
        nn.init.zeros_(self.sideslip[-1].weight)
        nn.init.zeros_(self.sideslip[-1].bias)
        self.wheel_rate_raw = nn.Parameter(torch.tensor(0.0))  # → the road wheel's rate in WHEEL_RATE_RANGE

    def forward(self, history, action, surface=None):
        veh = self.spec.vehicle
        vx, vy, yaw_rate = current_velocity(history)
        speed = _speed(vx, vy)
        tau, delta = action[:, cv.TAU], action[:, cv.STEER]
        accel = 10.0 * self.accel(torch.stack([tau, speed / 20.0], -1)).squeeze(-1)
        lever = veh.wheelbase_m * (veh.cg_to_rear_m / veh.wheelbase_m
                                   + self.sideslip((speed / 20.0)[:, None]).squeeze(-1))
        angle = no_slip_steer(speed, yaw_rate, lever, veh.wheelbase_m, veh.max_steer_rad)
        slow, fast = self.WHEEL_RATE_RANGE
        reach = (slow + (fast - slow) * torch.sigmoid(self.wheel_rate_raw)) * self.spec.dt / veh.max_steer_rad
        wheel = rate_limited_wheel(history[:, :, cv.HISTORY.index("prev_delta")], delta, reach)
        target = self.effective_angle(wheel, tau, speed)
        # Exact first-order step over dt (no overshoot however fast the response), then the rate limit.
        low, high = self.RESPONSE_RANGE
        response = low + (high - low) * torch.sigmoid(self.response((speed / 20.0)[:, None]).squeeze(-1))
        settled = target + (angle - target) * torch.exp(-response * self.spec.dt)
        rate = ((settled - angle) / self.spec.dt).clamp(-self.MAX_STEER_RATE, self.MAX_STEER_RATE)
        motion = kinematic_step(speed, angle, accel, lever, veh.wheelbase_m, self.spec.dt, rate)
        return delta_from_motion(*motion, history=history)

    def effective_angle(self, delta: torch.Tensor, tau: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """``[B]`` no-slip angle (rad) the car settles at with its road wheel at ``delta [B]`` (normalised,
        δ·δ_max rad) under throttle/brake ``tau [B]`` (−1…1) at ``speed [B]`` (m/s).

        Small commands: gain · δ · δ_max. Large ones follow the magic formula's shape, cap · sin(C·atan(x/C))
        of x = linear angle / cap: slope 1 at 0, a peak of ``cap`` (the angle at which v²·tan(angle)/L reaches
        the grip limit), then *less* turning as the command grows, as a car's tyres past their peak slip give (the
        PyBullet car at 32 m/s turns at 8 m/s² under δ = 0.05 and at 2 m/s² under δ = 0.5). A cap that merely
        held the peak let PPO steer at full lock at speed, which spun the real car."""
        veh = self.spec.vehicle
        gain = torch.sigmoid(self.steer_gain(torch.stack([speed / 20.0, tau], -1)).squeeze(-1))
        linear = gain * delta * veh.max_steer_rad
        grip = nn.functional.softplus(self.grip_raw)
        shape = 1.0 + 0.9 * torch.sigmoid(self.shape_raw)
        cap = torch.atan(grip * veh.wheelbase_m / speed.clamp_min(1.0) ** 2).clamp_max(veh.max_steer_rad)
        # cap · sin(C·atan(x/C)): slope 1 at 0, height cap at x = C·tan(π/2C), then down to cap · sin(Cπ/2).
        return cap * torch.sin(shape * torch.atan(linear / (cap * shape)))


# Physics Guard: each parameter is min + sigmoid(·)·(max − min).  (name, min, max)
GUARD = (
    ("b_front", 3.0, 15.0), ("c_front", 1.0, 2.5), ("mu_front", 0.05, 1.3), ("e_front", -2.0, 1.0),
    ("b_rear", 3.0, 15.0), ("c_rear", 1.0, 2.5), ("mu_rear", 0.05, 1.3), ("e_rear", -2.0, 1.0),
    ("drive_n", 1_000.0, 12_000.0), ("drive_power_w", 20_000.0, 250_000.0), ("brake_n", 1_000.0, 30_000.0),
    ("roll_n", 0.0, 400.0), ("drag_ns2", 0.0, 2.0), ("yaw_inertia", 1_500.0, 4_000.0),
    ("steer_gain", 0.3, 0.9), ("steer_rate", 0.3, 3.0),
)


class DeepDynamics(DynamicsModel):
    """Dynamic single track with drivetrain forces and Pacejka tyres; a GRU over the history estimates the
    physical parameters through the Physics Guard. The 0.1 s step is four RK4 substeps, blended to the
    kinematic model at low speed so it stays finite."""

    def __init__(self, spec: ModelSpec):
        super().__init__(spec)
        self.encoder = nn.GRU(11, spec.hidden, num_layers=1, batch_first=True)
        self.head = nn.Linear(spec.hidden, len(GUARD))
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        self.register_buffer("guard_min", torch.tensor([g[1] for g in GUARD]))
        self.register_buffer("guard_max", torch.tensor([g[2] for g in GUARD]))

    def parameters_from(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        """Physical parameters ``{name: [B]}`` estimated from the history, each inside its guard."""
        _, hidden = self.encoder(self.normalized_history(history))
        bounded = self.guard_min + torch.sigmoid(self.head(hidden[-1])) * (self.guard_max - self.guard_min)
        return {name: bounded[:, i] for i, (name, _, _) in enumerate(GUARD)}

    def forward(self, history, action, surface=None):
        return self.predict(history, action, self.parameters_from(history))

    def predict(self, history: torch.Tensor, action: torch.Tensor, p: dict[str, torch.Tensor]) -> torch.Tensor:
        vx, vy, w = current_velocity(history)
        tau, delta = action[:, cv.TAU], action[:, cv.STEER]
        # The road wheel starts where the previous command left it and moves towards the new one at a
        # learned rate (the steering actuator is rate-limited).
        start, target = p["steer_gain"] * history[:, -1, PREV_STEER], p["steer_gain"] * delta
        state = torch.stack([torch.zeros_like(vx)] * 3 + [vx, vy, w], -1)  # pose 0 in the body frame at t
        h = self.spec.dt / DYNAMIC_SUBSTEPS
        for i in range(DYNAMIC_SUBSTEPS):
            steer = _toward(start, target, p["steer_rate"] * (i + 0.5) * h)
            k1 = self._derivative(state, tau, steer, p)
            k2 = self._derivative(state + 0.5 * h * k1, tau, steer, p)
            k3 = self._derivative(state + 0.5 * h * k2, tau, steer, p)
            k4 = self._derivative(state + h * k3, tau, steer, p)
            state = self._bounded(state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
        steer = _toward(start, target, p["steer_rate"] * self.spec.dt)  # for the low-speed kinematic branch
        dynamic = delta_from_motion(*state.unbind(-1), history=history)
        accel = self._longitudinal_force(vx, tau, p) / self.spec.vehicle.mass_kg
        v = self.spec.vehicle
        kinematic = delta_from_motion(*kinematic_step(_speed(vx, vy), steer, accel, v.cg_to_rear_m,
                                                      v.wheelbase_m, self.spec.dt), history=history)
        blend = ((vx - BLEND[0]) / (BLEND[1] - BLEND[0])).clamp(0.0, 1.0).unsqueeze(-1)
        return blend * dynamic + (1 - blend) * kinematic

    def _longitudinal_force(self, vx: torch.Tensor, tau: torch.Tensor, p: dict[str, torch.Tensor]) -> torch.Tensor:
        moving = torch.tanh(vx / 0.5)  # smooth sign: brakes and rolling resistance oppose motion
        drive = torch.minimum(p["drive_n"], p["drive_power_w"] / vx.abs().clamp_min(1.0))  # torque, then power
        return (drive * tau.clamp_min(0) - p["brake_n"] * (-tau).clamp_min(0) * moving
                - p["roll_n"] * moving - p["drag_ns2"] * vx * vx.abs())

    def _derivative(self, s: torch.Tensor, tau: torch.Tensor, steer: torch.Tensor,
                    p: dict[str, torch.Tensor]) -> torch.Tensor:
        veh = self.spec.vehicle
        m, lf, lr = veh.mass_kg, veh.cg_to_front_m, veh.cg_to_rear_m
        yaw, vx, vy, w = s[:, cv.YAW], s[:, cv.VX], s[:, cv.VY], s[:, cv.YAW_RATE]
        vx_slip = vx.clamp_min(SLIP_SPEED_FLOOR)
        alpha_f = steer - torch.atan2(vy + lf * w, vx_slip)
        alpha_r = -torch.atan2(vy - lr * w, vx_slip)
        f_front = p["mu_front"] * m * G * lr / veh.wheelbase_m \
            * _pacejka(alpha_f, p["b_front"], p["c_front"], p["e_front"])
        f_rear = p["mu_rear"] * m * G * lf / veh.wheelbase_m * _pacejka(alpha_r, p["b_rear"], p["c_rear"], p["e_rear"])
        f_x = self._longitudinal_force(vx, tau, p)
        dvx = (f_x - f_front * torch.sin(steer)) / m + vy * w
        dvy = (f_rear + f_front * torch.cos(steer)) / m - vx * w
        dw = (f_front * lf * torch.cos(steer) - f_rear * lr) / p["yaw_inertia"]
        dx = vx * torch.cos(yaw) - vy * torch.sin(yaw)
        dy = vx * torch.sin(yaw) + vy * torch.cos(yaw)
        return torch.stack([dx, dy, w, dvx, dvy, dw], -1)

    @staticmethod
    def _bounded(s: torch.Tensor) -> torch.Tensor:
        """Keep a diverging substep finite (|vy| ≤ 40 m/s, |ω| ≤ 6 rad/s, vx ≥ -5 m/s)."""
        lo = s.new_tensor([-1e3, -1e3, -10.0, -5.0, -40.0, -6.0])
        hi = s.new_tensor([1e3, 1e3, 10.0, 80.0, 40.0, 6.0])
        return torch.nan_to_num(s).clamp(lo, hi)


def rate_limited_wheel(commands: torch.Tensor, command: torch.Tensor, reach: torch.Tensor | float) -> torch.Tensor:
    """``[B]`` normalised road-wheel position after the step under ``command [B]``, the wheel having
    followed the history's commands ``[B, H]`` (oldest first, each held one step), moving at most ``reach``
    (normalised units per step) each step.

    The replay starts from the history's mean command: a rate-limited wheel keeps whatever offset it had under
    a command that flips every step, and the car's sits near the middle of the flips; after a steady command
    or a ramp the replay has caught up long before t."""
    reach = torch.as_tensor(reach, dtype=commands.dtype, device=commands.device)
    wheel = commands.mean(1)
    for k in range(commands.shape[1]):
        wheel = _toward(wheel, commands[:, k], reach)
    return _toward(wheel, command, reach)


def _toward(start: torch.Tensor, target: torch.Tensor, reach: torch.Tensor) -> torch.Tensor:
    """``start`` moved towards ``target`` by at most ``reach`` (all ``[B]``, in one unit: rad or normalised)."""
    return start + torch.maximum(torch.minimum(target - start, reach), -reach)


def _pacejka(alpha: torch.Tensor, b: torch.Tensor, c: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    ba = b * alpha
    return torch.sin(c * torch.atan(ba - e * (ba - torch.atan(ba))))


def _speed(vx: torch.Tensor, vy: torch.Tensor) -> torch.Tensor:
    """``[B]`` |(vx, vy)| (m/s), as an operator every exporter knows (``torch.hypot`` has no ONNX form)."""
    return torch.linalg.vector_norm(torch.stack([vx, vy], -1), dim=-1)
