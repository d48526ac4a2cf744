"""The full-size car: its documented parameters and the URDF generated from them.

Numbers describe a mid-size AWD sedan (about a BMW 3-series / Toyota Camry): 1500 kg, wheelbase 2.7 m,
track 1.6 m, 0.32 m wheels, 120 kW. Derived figures (top speed, static loads) come from
:func:`top_speed_mps` and friends so docs and tests quote the same values the simulator uses.

Link tree, x forward, y left, z up, chassis origin at the centre of gravity (CG)::

    chassis ─┬─ susp_fl (prismatic z) ─ steer_fl (revolute z, carries the front-left wheel)
             ├─ susp_fr (prismatic z) ─ steer_fr (revolute z, carries the front-right wheel)
             ├─ susp_rl (prismatic z, carries the rear-left wheel)
             └─ susp_rr (prismatic z, carries the rear-right wheel)

The last link of each corner is the wheel carrier: it holds the wheel's mass and a sphere that touches the
ground. The wheel's *spin* is not a Bullet joint: the simulator integrates it (implicitly, so a stiff tyre
stays stable at 200 Hz) and applies the tyre force at the contact patch — which is why Bullet's Coulomb
contact friction never makes this car corner or brake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from s2s.core.config import Config, option

G = 9.81  # m/s²
CORNERS = ("fl", "fr", "rl", "rr")
HUB_MASS_KG = 0.5  # each suspension and steering link: small but non-zero, as Bullet requires


@dataclass(frozen=True)
class VehicleParams(Config):
    """Physical parameters of the simulated car (SI units)."""

    mass_kg: float = option(1500.0, "Total mass, sprung + unsprung.", gt=100)
    wheel_mass_kg: float = option(20.0, "Mass of one wheel with tyre and hub.", gt=0)
    wheelbase_m: float = option(2.7, "Front to rear axle distance.", gt=0.5)
    cg_to_front_m: float = option(1.2, "CG to front axle (the rear is wheelbase minus this).", gt=0)
    track_m: float = option(1.6, "Left to right wheel centre distance, both axles.", gt=0.5)
    cg_height_m: float = option(0.5, "CG height above the ground at rest.", gt=0.2)
    wheel_radius_m: float = option(0.32, "Loaded tyre radius.", gt=0.1)
    wheel_width_m: float = option(0.225, "Tyre width (for the wheel's inertia).", gt=0)
    spin_inertia_kgm2: float = option(
        2.5, "Spin inertia per wheel: tyre, rim and brake disc (about 1.0) plus the drivetrain's inertia "
        "reflected to the wheel.", gt=0)
    yaw_inertia_kgm2: float = option(2500.0, "Chassis inertia about z.", gt=0)
    roll_inertia_kgm2: float = option(550.0, "Chassis inertia about x.", gt=0)
    pitch_inertia_kgm2: float = option(2300.0, "Chassis inertia about y.", gt=0)
    body_length_m: float = option(4.7, "Body box length (collisions and drawing).", gt=0)
    body_width_m: float = option(1.82, "Body box width.", gt=0)
    body_height_m: float = option(0.6, "Body box height, centred on the CG.", gt=0)
    spring_n_per_m: float = option(40_000.0, "Suspension spring rate per wheel.", gt=0)
    damper_ns_per_m: float = option(3_500.0, "Suspension damping per wheel.", ge=0)
    suspension_travel_m: float = option(0.10, "Bump and rebound travel from the static position.", gt=0)
    max_steer_rad: float = option(0.6, "Maximum road-wheel angle (|delta| = 1), about 34 degrees.", gt=0, lt=1.2)
    max_steer_rate_rad_s: float = option(1.0, "Steering-rate limit of the road-wheel angle.", gt=0)
    max_drive_torque_nm: float = option(3_000.0, "Peak drive torque at the wheels, all wheels together.", gt=0)
    max_power_w: float = option(120_000.0, "Peak power at the wheels; torque falls as P / wheel speed.", gt=0)
    front_drive_share: float = option(0.4, "Share of drive torque sent to the front axle (AWD).", ge=0, le=1)
    max_brake_torque_nm: float = option(9_000.0, "Brake torque at tau = -1, all wheels together.", gt=0)
    front_brake_share: float = option(0.65, "Share of brake torque on the front axle.", ge=0, le=1)
    drag_area_m2: float = option(0.65, "Aerodynamic drag coefficient times frontal area (Cd·A).", ge=0)
    air_density_kg_m3: float = option(1.2, "Air density.", gt=0)
    rolling_resistance: float = option(0.012, "Rolling resistance coefficient (force / normal load).", ge=0)

    def validate(self) -> None:
        from s2s.core.errors import ConfigError

        if not 0 < self.cg_to_front_m < self.wheelbase_m:
            raise ConfigError(f"VehicleParams.cg_to_front_m = {self.cg_to_front_m}: must lie inside the wheelbase "
                              f"(0, {self.wheelbase_m})")
        clearance = self.cg_height_m - self.body_height_m / 2
        if self.suspension_travel_m >= clearance:
            raise ConfigError(f"VehicleParams.suspension_travel_m = {self.suspension_travel_m}: not below the "
                              f"ground clearance ({clearance:.2f} m); the body would touch the ground in bump")

    # --- derived figures ---------------------------------------------------------------------------

    @property
    def cg_to_rear_m(self) -> float:
        return self.wheelbase_m - self.cg_to_front_m

    @property
    def unsprung_mass_kg(self) -> float:
        """Wheels plus the small suspension links of the front corners."""
        return 4 * self.wheel_mass_kg + 2 * HUB_MASS_KG

    @property
    def chassis_mass_kg(self) -> float:
        return self.mass_kg - self.unsprung_mass_kg

    def corner_position(self, corner: str) -> tuple[float, float]:
        """(x, y) of a wheel centre relative to the CG, body frame (m)."""
        x = self.cg_to_front_m if corner[0] == "f" else -self.cg_to_rear_m
        y = self.track_m / 2 if corner[1] == "l" else -self.track_m / 2
        return x, y

    def static_spring_load_n(self, corner: str) -> float:
        """Spring force that holds the chassis at its design height (the preload), N."""
        share = self.cg_to_rear_m / self.wheelbase_m if corner[0] == "f" else self.cg_to_front_m / self.wheelbase_m
        return self.chassis_mass_kg * G * share / 2


def top_speed_mps(p: VehicleParams) -> float:
    """Speed where full power balances drag and rolling resistance (Newton's method on P = F·v)."""
    v = 50.0
    for _ in range(50):
        force = 0.5 * p.air_density_kg_m3 * p.drag_area_m2 * v * v + p.rolling_resistance * p.mass_kg * G
        residual = force * v - p.max_power_w
        slope = 1.5 * p.air_density_kg_m3 * p.drag_area_m2 * v * v + p.rolling_resistance * p.mass_kg * G
        v -= residual / slope
    return v


def make_urdf(p: VehicleParams) -> str:
    """The car as URDF text (see the module docstring for the link tree)."""
    wheel_z = p.wheel_radius_m - p.cg_height_m  # wheel centre relative to the CG at design height
    links = [_link("chassis", p.chassis_mass_kg, (p.roll_inertia_kgm2, p.pitch_inertia_kgm2, p.yaw_inertia_kgm2),
                   f'<box size="{p.body_length_m} {p.body_width_m} {p.body_height_m}"/>')]
    joints = []
    r, w, m = p.wheel_radius_m, p.wheel_width_m, p.wheel_mass_kg
    wheel_inertia = (m * (3 * r * r + w * w) / 12, 0.5 * m * r * r, m * (3 * r * r + w * w) / 12)
    # A sphere: one contact point straight under the hub whatever the camber (a cylinder's rim point jumps).
    wheel_shape = f'<sphere radius="{r}"/>'
    for corner in CORNERS:
        x, y = p.corner_position(corner)
        front = corner[0] == "f"
        susp = f"susp_{corner}"
        if front:
            links.append(_link(susp, HUB_MASS_KG, (1e-2, 1e-2, 1e-2)))
        else:
            links.append(_link(susp, m, wheel_inertia, wheel_shape))
        joints.append(_joint(susp, "prismatic", "chassis", susp, (x, y, wheel_z), "0 0 1",
                             f'<limit lower="{-p.suspension_travel_m}" upper="{p.suspension_travel_m}" '
                             'effort="1e6" velocity="100"/>'))
        if front:
            steer = f"steer_{corner}"
            links.append(_link(steer, m, wheel_inertia, wheel_shape))
            joints.append(_joint(steer, "revolute", susp, steer, (0, 0, 0), "0 0 1",
                                 f'<limit lower="{-p.max_steer_rad * 1.2}" upper="{p.max_steer_rad * 1.2}" '
                                 'effort="1e6" velocity="100"/>'))
    body = "\n".join(links + joints)
    return f'<?xml version="1.0"?>\n<robot name="s2s_sedan">\n{body}\n</robot>\n'


def _link(name: str, mass: float, inertia: tuple[float, float, float], collision: str | None = None) -> str:
    ixx, iyy, izz = inertia
    geometry = f"<collision><geometry>{collision}</geometry></collision>" if collision else ""
    return (f'<link name="{name}"><inertial><origin xyz="0 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>{geometry}</link>')


def _joint(name: str, kind: str, parent: str, child: str, xyz: tuple[float, float, float], axis: str,
           extra: str) -> str:
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/><axis xyz="{axis}"/>{extra}</joint>')


def ackermann_angles(delta: float, p: VehicleParams) -> tuple[float, float]:
    """Left and right road-wheel angles (rad) for a mean road-wheel angle ``delta`` (rad, > 0 = left)."""
    if abs(delta) < 1e-6:
        return delta, delta
    radius = p.wheelbase_m / math.tan(delta)  # signed turn radius at the rear axle centre
    left = math.atan(p.wheelbase_m / (radius - p.track_m / 2))
    right = math.atan(p.wheelbase_m / (radius + p.track_m / 2))
    return left, right
