"""Tyre forces and wheel spin: an isotropic combined-slip Pacejka magic formula, integrated implicitly.

For one wheel with contact-patch velocity ``(v_cx, v_cy)`` in its ground frame (x along the wheel's heading,
y to its left) and rolling speed ``ω·r``, the slip velocity is ``(v_cx − ω·r, v_cy)`` and the theoretical
slip ``s = −slip_velocity / max(|v_cx|, |ω·r|, V_LOW)``. The force has magnitude
``μ·F_z · sin(C·atan(B·|s| − E·(B·|s| − atan(B·|s|))))`` and points along ``s`` (against the slip), so
longitudinal and lateral grip share one friction circle. μ, B, C, E come from the surface under the wheel:
ice lowers both the grip (D = μ·F_z) and the stiffness (B·C·D).

Wheel spin obeys ``I·dω/dt = T_drive − r·F_x(ω) − T_resist·sign(ω)``. At 200 Hz an explicit step of this
is unstable (the tyre's slope is steep against a wheel's small inertia), so :func:`advance_wheel` takes a
linearised backward-Euler step, then treats brake and rolling resistance as Coulomb friction that can stop the
wheel but never reverse it. The forces handed to the car are those at the wheel's new spin, each capped by the
force that would cancel its slip in one step (the car's side of the same stability limit), which also makes a
tyre at rest hold like static friction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from s2s.core.config import Config, option

V_LOW = 0.5  # m/s: floor of the slip denominator; below it the one-step cap governs
_EPS_OMEGA = 1e-3  # rad/s: finite-difference step for dF_x/dω


@dataclass(frozen=True)
class SurfaceType(Config):
    """Tyre-road coefficients of one surface (simplified magic formula, after MathWorks' table)."""

    mu: float = option(1.0, "Peak friction coefficient.", gt=0, le=2)
    b: float = option(10.0, "Stiffness factor B.", gt=0)
    c: float = option(1.9, "Shape factor C.", gt=0, lt=2.5)
    e: float = option(0.97, "Curvature factor E.", le=1)


def magic_formula(slip: float, s: SurfaceType) -> float:
    """Normalised force F / (μ·F_z) at slip magnitude ``slip`` ≥ 0."""
    bs = s.b * slip
    return math.sin(s.c * math.atan(bs - s.e * (bs - math.atan(bs))))


def slip_force(v_cx: float, v_cy: float, omega_r: float, fz: float, s: SurfaceType) -> tuple[float, float]:
    """Tyre force on the car ``(F_x, F_y)`` (N, wheel ground frame) before any stability cap."""
    if fz <= 0.0:
        return 0.0, 0.0
    denom = max(abs(v_cx), abs(omega_r), V_LOW)
    sx, sy = (omega_r - v_cx) / denom, -v_cy / denom
    slip = math.hypot(sx, sy)
    if slip < 1e-12:
        return 0.0, 0.0
    magnitude = s.mu * fz * magic_formula(slip, s)
    return magnitude * sx / slip, magnitude * sy / slip


class WheelStep(NamedTuple):
    omega: float  # rad/s, new spin (forward rolling > 0)
    fx: float  # N, force on the car along the wheel heading
    fy: float  # N, force on the car to the wheel's left
    slip_ratio: float  # (ωr − v_cx) / max(|v_cx|, |ωr|, V_LOW)
    slip_angle: float  # rad, angle of the contact velocity from the wheel heading


def advance_wheel(omega: float, drive_nm: float, resist_nm: float, v_cx: float, v_cy: float, fz: float,
                  s: SurfaceType, radius: float, inertia: float, car_mass_share: float, dt: float) -> WheelStep:
    """One physics step of a wheel's spin and the tyre force it puts on the car.

    Args: spin ``omega`` (rad/s); ``drive_nm`` drive torque (N·m, signed); ``resist_nm`` ≥ 0 brake plus
    rolling-resistance torque (N·m, opposes spin); contact-patch velocity ``v_cx``, ``v_cy`` (m/s, wheel
    ground frame); normal load ``fz`` (N); surface; wheel radius (m), spin inertia (kg·m²), the share of the
    car's mass this wheel carries (kg, for the one-step cap); step ``dt`` (s).
    """
    f0 = slip_force(v_cx, v_cy, omega * radius, fz, s)[0]
    slope = (slip_force(v_cx, v_cy, (omega + _EPS_OMEGA) * radius, fz, s)[0] - f0) / _EPS_OMEGA
    damping = inertia + radius * max(slope, 0.0) * dt  # backward Euler: the tyre's stiffness acts implicitly
    free = omega + (drive_nm - radius * f0) * dt / damping
    stop = resist_nm * dt / damping
    new_omega = 0.0 if abs(free) <= stop else free - math.copysign(stop, free)

    fx, fy = slip_force(v_cx, v_cy, new_omega * radius, fz, s)
    cap_x = car_mass_share * abs(v_cx - new_omega * radius) / dt
    cap_y = car_mass_share * abs(v_cy) / dt
    fx = max(-cap_x, min(cap_x, fx))
    fy = max(-cap_y, min(cap_y, fy))
    denom = max(abs(v_cx), abs(new_omega * radius), V_LOW)
    slip_angle = math.atan2(v_cy, max(abs(v_cx), V_LOW))
    return WheelStep(new_omega, fx, fy, (new_omega * radius - v_cx) / denom, slip_angle)
