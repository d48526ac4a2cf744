"""The PyBullet car: a sprung multibody chassis on a plane, driven by our own tyres.

Bullet integrates the chassis, the suspension and the steering knuckles; its contacts supply only the
normal load under each wheel (their friction is zero). Each physics step the car

1. reads the knuckle states, the contact normal loads and the suspension travel (three batched calls),
2. advances each wheel's spin and computes its tyre force from the surface under that wheel
   (:func:`s2s.core.sim.tyre.advance_wheel`), applied at the contact patch,
3. applies spring-damper suspension forces, the rate-limited Ackermann steering, aerodynamic drag,
4. steps Bullet and records a :class:`VehicleState`.

Bullet defaults that silently ruin a full-size car are undone in :meth:`PyBulletCar._build` (link damping,
joint velocity caps, default velocity motors); see ``docs/simulator.md``.
"""

from __future__ import annotations

import math
import os
import tempfile

from s2s.core.sim._quiet import silenced_c_stdout

with silenced_c_stdout():
    import pybullet as pb
    from pybullet_utils import bullet_client

from s2s.core.conventions import ASPHALT, wrap_angle
from s2s.core.sim.interface import Rates, Simulator, VehicleState, WheelState
from s2s.core.sim.surface import SurfaceMap
from s2s.core.sim.tyre import advance_wheel
from s2s.core.sim.vehicle import CORNERS, G, VehicleParams, ackermann_angles, make_urdf

SETTLE_S = 1.0  # s of standstill before the reset snapshot, so springs and contacts are at rest
STEER_GAINS = dict(positionGain=0.5, velocityGain=1.0, force=2.0e4)


class PyBulletCar(Simulator):
    """One car in its own Bullet client (``DIRECT``: no window), deterministic for a command sequence."""

    def __init__(self, params: VehicleParams | None = None, surface_map: SurfaceMap | None = None,
                 rates: Rates | None = None, solver_iterations: int = 10):
        self.params = params or VehicleParams()
        self.surface_map = surface_map or SurfaceMap()
        self.rates = rates or Rates()
        self._dt = self.rates.physics_dt
        with silenced_c_stdout():
            self._client = bullet_client.BulletClient(connection_mode=pb.DIRECT)
        self._build(solver_iterations)
        self._settle()
        self._substeps: list[VehicleState] = []
        self.reset()

    # --- construction -----------------------------------------------------------------------------

    def _build(self, solver_iterations: int) -> None:
        c, p = self._client, self.params
        c.setGravity(0, 0, -G)
        c.setTimeStep(self._dt)
        c.setPhysicsEngineParameter(numSolverIterations=solver_iterations, deterministicOverlappingPairs=1)
        self._plane = c.createMultiBody(0, c.createCollisionShape(pb.GEOM_PLANE))
        c.changeDynamics(self._plane, -1, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0)
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="s2s-car-")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(make_urdf(p))
            self._car = c.loadURDF(path, [0, 0, p.cg_height_m], flags=pb.URDF_USE_INERTIA_FROM_FILE)
        finally:
            os.unlink(path)
        joints = {c.getJointInfo(self._car, j)[1].decode(): j for j in range(c.getNumJoints(self._car))}
        self._susp = [joints[f"susp_{k}"] for k in CORNERS]
        self._steer = [joints["steer_fl"], joints["steer_fr"]]
        self._carriers = [joints.get(f"steer_{k}", joints[f"susp_{k}"]) for k in CORNERS]
        self._corner_of_link = {link: i for i, link in enumerate(self._carriers)}
        for link in range(-1, c.getNumJoints(self._car)):
            # Bullet's defaults: 0.04 linear/angular damping caps top speed near 11 m/s; 100 rad/s joint cap.
            c.changeDynamics(self._car, link, linearDamping=0.0, angularDamping=0.0, maxJointVelocity=1000.0)
        for link in self._carriers:
            # Contacts carry only the normal load; the tyre model makes every horizontal force.
            c.changeDynamics(self._car, link, lateralFriction=0.0, rollingFriction=0.0, spinningFriction=0.0)
        all_joints = list(joints.values())
        c.setJointMotorControlArray(self._car, all_joints, pb.VELOCITY_CONTROL, forces=[0.0] * len(all_joints))
        self._preload = [p.static_spring_load_n(k) for k in CORNERS]
        self._mass_share = [p.mass_kg * (p.cg_to_rear_m if k[0] == "f" else p.cg_to_front_m) / p.wheelbase_m / 2
                            for k in CORNERS]
        self._drive_share = [p.front_drive_share / 2] * 2 + [(1 - p.front_drive_share) / 2] * 2
        self._brake_share = [p.front_brake_share / 2] * 2 + [(1 - p.front_brake_share) / 2] * 2

    def _settle(self) -> None:
        """Let the car sink onto its springs at rest, then snapshot it for every later reset."""
        self._omega = [0.0] * 4
        self._steer_rad = 0.0
        self._last_velocity = (0.0, 0.0, 0.0)
        for _ in range(int(SETTLE_S / self._dt)):
            self._physics_step(0.0, 0.0)
        self._rest_z = self._client.getBasePositionAndOrientation(self._car)[0][2]
        self._snapshot = self._client.saveState()

    # --- Simulator interface ------------------------------------------------------------------------

    def reset(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, speed: float = 0.0) -> VehicleState:
        c = self._client
        c.restoreState(self._snapshot)
        c.resetBasePositionAndOrientation(self._car, [x, y, self._rest_z], c.getQuaternionFromEuler([0, 0, yaw]))
        c.resetBaseVelocity(self._car, [speed * math.cos(yaw), speed * math.sin(yaw), 0.0], [0.0, 0.0, 0.0])
        self._omega = [speed / self.params.wheel_radius_m] * 4
        self._steer_rad = 0.0
        self._ticks = 0  # physics steps since reset: time is ticks / rate, free of accumulated rounding
        self._last_velocity = (speed * math.cos(yaw), speed * math.sin(yaw), 0.0)
        static = tuple(self._mass_share[i] * G for i in range(4))
        self._wheels = WheelState(static, (0.0,) * 4, (0.0,) * 4, (0.0,) * 4, (0.0,) * 4, tuple(self._omega),
                                  tuple(self.surface_map.coefficients(ASPHALT).mu for _ in range(4)), (ASPHALT,) * 4)
        self._state = self._read_state(0.0, 0.0)
        self._substeps = []
        return self._state

    def step(self, tau: float, delta: float) -> VehicleState:
        tau = max(-1.0, min(1.0, float(tau)))
        delta = max(-1.0, min(1.0, float(delta)))
        self._substeps = []
        for _ in range(self.rates.substeps):
            self._physics_step(tau, delta)  # torques and external forces are cleared by Bullet after each step
            self._ticks += 1
            self._state = self._read_state(tau, delta)
            self._substeps.append(self._state)
        return self._state

    @property
    def substeps(self) -> list[VehicleState]:
        return self._substeps

    @property
    def state(self) -> VehicleState:
        return self._state

    def close(self) -> None:
        if self._client is not None:
            self._client.disconnect()
            self._client = None

    # --- one physics step ---------------------------------------------------------------------------

    def _physics_step(self, tau: float, delta: float) -> None:
        c, p, car = self._client, self.params, self._car
        links = c.getLinkStates(car, self._carriers, computeLinkVelocity=1)
        fz = [0.0] * 4
        for contact in c.getContactPoints(car, self._plane):
            corner = self._corner_of_link.get(contact[3])
            if corner is not None:
                fz[corner] += contact[9]
        drive = self._drive_torque(tau)
        brake = -tau * p.max_brake_torque_nm if tau < 0 else 0.0
        r = p.wheel_radius_m
        fx, fy, slip, alpha, mu, surface = [], [], [], [], [], []
        for i, (pos, orn, *_rest) in enumerate(links):
            lin, ang = links[i][6], links[i][7]
            hx, hy = _heading(orn)
            # Velocity of the carrier's ground point (the contact patch), then in the wheel's ground frame.
            vcx_w, vcy_w = lin[0] - r * ang[1], lin[1] + r * ang[0]
            v_cx, v_cy = vcx_w * hx + vcy_w * hy, -vcx_w * hy + vcy_w * hx
            cx, cy = pos[0], pos[1]
            kind, coeffs = self.surface_map.grip_at(cx, cy)
            resist = brake * self._brake_share[i] + p.rolling_resistance * fz[i] * r
            w = advance_wheel(self._omega[i], drive * self._drive_share[i], resist, v_cx, v_cy, fz[i], coeffs,
                              r, p.spin_inertia_kgm2, self._mass_share[i], self._dt)
            self._omega[i] = w.omega
            c.applyExternalForce(car, self._carriers[i], [w.fx * hx - w.fy * hy, w.fx * hy + w.fy * hx, 0.0],
                                 [cx, cy, pos[2] - r], pb.WORLD_FRAME)
            fx.append(w.fx), fy.append(w.fy), slip.append(w.slip_ratio), alpha.append(w.slip_angle)
            mu.append(coeffs.mu), surface.append(kind)
        self._wheels = WheelState(tuple(fz), tuple(fx), tuple(fy), tuple(slip), tuple(alpha), tuple(self._omega),
                                  tuple(mu), tuple(surface))
        self._apply_suspension()
        self._apply_steering(delta)
        self._apply_drag()
        c.stepSimulation()

    def _drive_torque(self, tau: float) -> float:
        """Total drive torque at the wheels (N·m): τ·min(T_max, P_max / mean wheel speed)."""
        if tau <= 0.0:
            return 0.0
        p = self.params
        spin = sum(s * abs(w) for s, w in zip(self._drive_share, self._omega))  # driven-wheel mean spin
        return tau * min(p.max_drive_torque_nm, p.max_power_w / max(spin, 1e-3))

    def _apply_suspension(self) -> None:
        p = self.params
        states = self._client.getJointStates(self._car, self._susp)
        # Joint position > 0 is bump; the spring pushes the wheel down (and the chassis up) by preload + k·x + c·v.
        forces = [-(pre + p.spring_n_per_m * s[0] + p.damper_ns_per_m * s[1]) for pre, s in zip(self._preload, states)]
        self._client.setJointMotorControlArray(self._car, self._susp, pb.TORQUE_CONTROL, forces=forces)

    def _apply_steering(self, delta: float) -> None:
        p = self.params
        target = delta * p.max_steer_rad
        step = p.max_steer_rate_rad_s * self._dt
        self._steer_rad += max(-step, min(step, target - self._steer_rad))
        left, right = ackermann_angles(self._steer_rad, p)
        self._client.setJointMotorControlArray(
            self._car, self._steer, pb.POSITION_CONTROL, targetPositions=[left, right],
            forces=[STEER_GAINS["force"]] * 2, positionGains=[STEER_GAINS["positionGain"]] * 2,
            velocityGains=[STEER_GAINS["velocityGain"]] * 2)

    def _apply_drag(self) -> None:
        p = self.params
        vx, vy, _ = self._last_velocity
        k = -0.5 * p.air_density_kg_m3 * p.drag_area_m2 * math.hypot(vx, vy)
        pos = self._client.getBasePositionAndOrientation(self._car)[0]
        self._client.applyExternalForce(self._car, -1, [k * vx, k * vy, 0.0], pos, pb.WORLD_FRAME)

    def _read_state(self, tau: float, delta: float) -> VehicleState:
        c = self._client
        pos, orn = c.getBasePositionAndOrientation(self._car)
        lin, ang = c.getBaseVelocity(self._car)
        m = c.getMatrixFromQuaternion(orn)  # row-major R (body → world); columns are the body axes
        to_body = lambda v: (m[0] * v[0] + m[3] * v[1] + m[6] * v[2],  # noqa: E731
                             m[1] * v[0] + m[4] * v[1] + m[7] * v[2],
                             m[2] * v[0] + m[5] * v[1] + m[8] * v[2])
        vb, wb = to_body(lin), to_body(ang)
        dv = [(a - b) / self._dt for a, b in zip(lin, self._last_velocity)]
        ab = to_body(dv)
        self._last_velocity = lin
        roll, pitch, yaw = c.getEulerFromQuaternion(orn)
        return VehicleState(
            t=self._ticks / self.rates.physics_hz, x=pos[0], y=pos[1], z=pos[2], roll=roll, pitch=pitch,
            yaw=wrap_angle(yaw),
            vx=vb[0], vy=vb[1], vz=vb[2], roll_rate=wb[0], pitch_rate=wb[1], yaw_rate=wb[2], ax=ab[0], ay=ab[1],
            tau=tau, delta=delta, steer_rad=self._steer_rad, surface=self.surface_map.surface_at(pos[0], pos[1]),
            wheels=self._wheels)


def _heading(orn: tuple[float, float, float, float]) -> tuple[float, float]:
    """Unit vector of a link's x axis projected on the ground plane (world frame)."""
    x, y, z, w = orn
    hx, hy = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z)
    norm = math.hypot(hx, hy)
    return hx / norm, hy / norm
