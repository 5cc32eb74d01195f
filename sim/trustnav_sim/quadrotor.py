"""A point-mass quadrotor with thrust, tilt and drag limits, a lagged attitude and a tracking controller.

One model flies both the dataset's expert trajectories and the simulated ArduPilot vehicle, so the
motion the planner learns from is the motion the simulated vehicle can actually fly.

Frames: world ENU (z up), body FLU; quaternions [w, x, y, z] rotate body vectors into the world.
The model is deterministic: the same state, targets and time steps give the same trajectory.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

logger = logging.getLogger(__name__)

GRAVITY = 9.80665  # [m/s^2]


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical limits and controller gains of the vehicle (SI units).

    Drag force is -(drag_linear * v + drag_quadratic * |v| * v) [N]; the thrust direction and the
    yaw follow their commands through a first-order lag of attitude_time_constant_s.
    """

    mass_kg: float = 1.5
    thrust_to_weight: float = 2.5
    max_tilt_rad: float = math.radians(35.0)
    drag_linear: float = 0.10  # [N/(m/s)]
    drag_quadratic: float = 0.05  # [N/(m/s)^2]
    attitude_time_constant_s: float = 0.08
    max_speed_mps: float = 5.0  # horizontal speed limit of the velocity reference
    max_climb_mps: float = 2.5  # vertical speed limit of the velocity reference
    max_yaw_rate_rps: float = math.radians(120.0)
    radius_m: float = 0.2  # collision radius used by planners and checks
    floor_z_m: float = 0.0
    physics_rate_hz: float = 200.0
    # Cascaded P (position) -> P (velocity) gains; the velocity loop is kept well below the attitude
    # bandwidth (1 / attitude_time_constant_s) so the lag does not make it ring.
    position_gain: float = 1.6  # [1/s]
    velocity_gain: float = 4.0  # [1/s]

    def __post_init__(self) -> None:
        positive = {
            "mass_kg": self.mass_kg,
            "attitude_time_constant_s": self.attitude_time_constant_s,
            "max_speed_mps": self.max_speed_mps,
            "max_climb_mps": self.max_climb_mps,
            "max_yaw_rate_rps": self.max_yaw_rate_rps,
            "physics_rate_hz": self.physics_rate_hz,
            "position_gain": self.position_gain,
            "velocity_gain": self.velocity_gain,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(
                    f"QuadrotorParams.{name} must be a finite number > 0, got {value!r}"
                )
        if not (math.isfinite(self.thrust_to_weight) and self.thrust_to_weight > 1.0):
            raise ValueError(
                f"QuadrotorParams.thrust_to_weight must be > 1 (the vehicle must lift itself), "
                f"got {self.thrust_to_weight!r}"
            )
        if not (0.0 < self.max_tilt_rad < math.radians(80.0)):
            raise ValueError(
                f"QuadrotorParams.max_tilt_rad must be in (0, 80 deg), got {self.max_tilt_rad!r} rad"
            )
        for name in ("drag_linear", "drag_quadratic", "radius_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(
                    f"QuadrotorParams.{name} must be a finite number >= 0, got {value!r}"
                )
        if not math.isfinite(self.floor_z_m):
            raise ValueError(f"QuadrotorParams.floor_z_m must be finite, got {self.floor_z_m!r}")
        if self.attitude_time_constant_s < 2.0 / self.physics_rate_hz:
            raise ValueError(
                "QuadrotorParams.attitude_time_constant_s must be at least two physics steps "
                f"({2.0 / self.physics_rate_hz:.4f} s at {self.physics_rate_hz} Hz), "
                f"got {self.attitude_time_constant_s}"
            )

    @property
    def max_thrust_n(self) -> float:
        return self.thrust_to_weight * self.mass_kg * GRAVITY


@dataclass
class QuadrotorState:
    """Vehicle state. position [m] and velocity [m/s] in world ENU; orientation [w, x, y, z] body
    FLU -> world ENU; angular_velocity [rad/s] in body FLU; time_s since the model started."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    on_ground: bool = False
    time_s: float = 0.0

    def __post_init__(self) -> None:
        self.position = _vector3(self.position, "position")
        self.velocity = _vector3(self.velocity, "velocity")
        self.angular_velocity = _vector3(self.angular_velocity, "angular_velocity")
        q = np.asarray(self.orientation, dtype=float).reshape(-1)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise ValueError(
                f"QuadrotorState.orientation must be a finite non-zero (4,) [w,x,y,z], got {q}"
            )
        self.orientation = q / np.linalg.norm(q)

    def copy(self) -> QuadrotorState:
        return QuadrotorState(
            self.position.copy(),
            self.velocity.copy(),
            self.orientation.copy(),
            self.angular_velocity.copy(),
            self.on_ground,
            self.time_s,
        )

    @property
    def rotation(self) -> np.ndarray:
        """3x3 rotation body FLU -> world ENU."""
        return quaternion_to_matrix(self.orientation)

    @property
    def roll_pitch_yaw(self) -> tuple[float, float, float]:
        """ZYX Euler angles [rad] of the body in the world."""
        return matrix_to_roll_pitch_yaw(self.rotation)

    @property
    def yaw(self) -> float:
        return self.roll_pitch_yaw[2]

    @property
    def tilt_rad(self) -> float:
        """Angle [rad] between the body z axis (thrust direction) and world up."""
        return float(np.arccos(np.clip(self.rotation[2, 2], -1.0, 1.0)))


@dataclass(frozen=True)
class TrackingTarget:
    """A setpoint in world ENU with optional parts, like ArduPilot's SET_POSITION_TARGET type_mask.

    - position only: fly to and hold the position;
    - velocity only: track the velocity (position ignored);
    - position + velocity (+ acceleration): track a trajectory with feed-forward;
    - acceleration alone is added as feed-forward to whatever else is given;
    - nothing given: brake to zero velocity.
    yaw [rad] (ENU, from +x towards +y) or yaw_rate [rad/s]; with neither, the heading is kept.
    """

    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    acceleration: np.ndarray | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    # Float tuples of the vectors, made once: the controller reads them at every physics step.
    _floats: tuple = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        floats = []
        for name in ("position", "velocity", "acceleration"):
            value = getattr(self, name)
            if value is not None:
                value = _vector3(value, f"TrackingTarget.{name}")
                object.__setattr__(self, name, value)
                floats.append(tuple(float(x) for x in value))
            else:
                floats.append(None)
        object.__setattr__(self, "_floats", tuple(floats))
        for name in ("yaw", "yaw_rate"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"TrackingTarget.{name} must be finite, got {value!r}")


@dataclass(frozen=True)
class ThrustCommand:
    """Controller output: thrust vector [N] (3,) in world ENU and the commanded yaw [rad]."""

    thrust: np.ndarray
    yaw: float


class TrackingController:
    """Cascaded position -> velocity -> acceleration controller producing a limited thrust vector.

    Vertical thrust has priority: the horizontal part is cut to respect both the tilt limit and the
    maximum total thrust, as ArduPilot's attitude controller does when it saturates.
    """

    def __init__(self, params: QuadrotorParams) -> None:
        self.params = params

    def command(self, state: QuadrotorState, target: TrackingTarget, dt: float) -> ThrustCommand:
        """Thrust [N] and yaw [rad] for ``target`` given ``state``; dt [s] integrates yaw_rate."""
        thrust = _thrust_command(self.params, tuple(state.position), tuple(state.velocity), target)
        return ThrustCommand(np.array(thrust), _yaw_command(self.params, state.yaw, target, dt))


def limit_thrust(thrust: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """Clip a world thrust vector [N] (3,) to [0, max thrust] with tilt <= max_tilt_rad, keeping the
    vertical component first and shortening the horizontal one."""
    return np.array(_limit_thrust(float(thrust[0]), float(thrust[1]), float(thrust[2]), params))


class Quadrotor:
    """The vehicle: integrates gravity, thrust, drag, attitude lag and floor contact at a fixed rate.

    ``step(dt, target)`` advances by dt [s] in equal substeps of at most 1 / physics_rate_hz;
    ``target=None`` means motors idle (disarmed: no thrust). The integration runs on Python floats
    (3-vectors through numpy cost more than the arithmetic), the state is exposed as arrays.
    """

    def __init__(
        self, params: QuadrotorParams | None = None, state: QuadrotorState | None = None
    ) -> None:
        self.params = params or QuadrotorParams()
        self.controller = TrackingController(self.params)
        self.reset(state or QuadrotorState())

    def reset(self, state: QuadrotorState) -> None:
        """Place the vehicle in ``state`` (e.g. a sampled start with velocity v0)."""
        p = self.params
        self._position = [float(x) for x in state.position]
        self._velocity = [float(x) for x in state.velocity]
        self._roll, self._pitch, self._yaw = state.roll_pitch_yaw
        self._rates = tuple(float(x) for x in state.angular_velocity)
        self._time = float(state.time_s)
        self._on_ground = bool(state.on_ground)
        if self._position[2] <= p.floor_z_m:
            self._position[2] = p.floor_z_m
            self._on_ground = True
        self._thrust = 0.0 if self._on_ground else p.mass_kg * GRAVITY

    @property
    def state(self) -> QuadrotorState:
        """A copy of the current state."""
        return QuadrotorState(
            position=np.array(self._position),
            velocity=np.array(self._velocity),
            orientation=roll_pitch_yaw_to_quaternion(self._roll, self._pitch, self._yaw),
            angular_velocity=np.array(self._rates),
            on_ground=self._on_ground,
            time_s=self._time,
        )

    @property
    def position(self) -> np.ndarray:
        """[m] (3,) world ENU, without building a whole state."""
        return np.array(self._position)

    @property
    def velocity(self) -> np.ndarray:
        """[m/s] (3,) world ENU, without building a whole state."""
        return np.array(self._velocity)

    def step(self, dt: float, target: TrackingTarget | None) -> QuadrotorState:
        """Advance by dt [s] (> 0) tracking ``target`` (None: motors idle). Returns the new state."""
        self.advance(dt, target)
        return self.state

    def advance(self, dt: float, target: TrackingTarget | None) -> None:
        """``step`` without building the returned state (for hot loops)."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"Quadrotor.step: dt must be a finite number > 0, got {dt!r}")
        n_sub = max(1, math.ceil(dt * self.params.physics_rate_hz - 1e-9))
        sub_dt = dt / n_sub
        for _ in range(n_sub):
            self._substep(sub_dt, target)

    def _substep(self, dt: float, target: TrackingTarget | None) -> None:
        p = self.params
        roll, pitch, yaw = self._roll, self._pitch, self._yaw
        current = _thrust_direction(roll, pitch, yaw)
        if target is None:
            direction_cmd, thrust_cmd, yaw_cmd = current, 0.0, yaw
        else:
            f = _thrust_command(p, self._position, self._velocity, target)
            thrust_cmd = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
            direction_cmd = (
                (f[0] / thrust_cmd, f[1] / thrust_cmd, f[2] / thrust_cmd)
                if thrust_cmd > 1e-9
                else current
            )
            yaw_cmd = _yaw_command(p, yaw, target, dt)
        # First-order lag on thrust direction, magnitude and yaw: a stand-in for the attitude loop.
        alpha = 1.0 - math.exp(-dt / p.attitude_time_constant_s)
        d = [c + alpha * (t - c) for c, t in zip(current, direction_cmd, strict=True)]
        norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        direction = _clip_tilt((d[0] / norm, d[1] / norm, d[2] / norm), p.max_tilt_rad)
        self._thrust += alpha * (thrust_cmd - self._thrust)
        max_yaw_step = p.max_yaw_rate_rps * dt
        new_yaw = _wrap(yaw + min(max(_wrap(yaw_cmd - yaw) * alpha, -max_yaw_step), max_yaw_step))
        new_roll, new_pitch = _roll_pitch_for(direction, new_yaw)

        v = self._velocity
        drag = p.drag_linear + p.drag_quadratic * math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        accel = [(self._thrust * direction[k] - drag * v[k]) / p.mass_kg for k in range(3)]
        accel[2] -= GRAVITY
        # Semi-implicit Euler: stable for the drag and gain ranges used here.
        velocity = [v[k] + accel[k] * dt for k in range(3)]
        position = [self._position[k] + velocity[k] * dt for k in range(3)]
        on_ground = False
        if position[2] <= p.floor_z_m:
            position[2] = p.floor_z_m
            # Resting on the floor: friction stops the vehicle until thrust exceeds weight.
            if velocity[2] <= 0.0:
                velocity = [0.0, 0.0, 0.0]
                on_ground = accel[2] <= 0.0
        self._rates = _body_rates(
            (new_roll, new_pitch),
            ((new_roll - roll) / dt, (new_pitch - pitch) / dt, _wrap(new_yaw - yaw) / dt),
        )
        self._position, self._velocity, self._on_ground = position, velocity, on_ground
        self._roll, self._pitch, self._yaw = new_roll, new_pitch, new_yaw
        self._time += dt


def _thrust_command(
    p: QuadrotorParams, position: Sequence[float], velocity: Sequence[float], target: TrackingTarget
) -> tuple[float, float, float]:
    """World thrust vector [N] for the cascaded P-P loops, gravity and drag cancelled, limited."""
    target_position, target_velocity, target_acceleration = target._floats
    vref = [0.0, 0.0, 0.0] if target_velocity is None else list(target_velocity)
    if target_position is not None:
        for k in range(3):
            vref[k] += p.position_gain * (target_position[k] - position[k])
    h = math.hypot(vref[0], vref[1])
    if h > p.max_speed_mps:
        vref[0], vref[1] = vref[0] * p.max_speed_mps / h, vref[1] * p.max_speed_mps / h
    vref[2] = min(max(vref[2], -p.max_climb_mps), p.max_climb_mps)
    accel = [p.velocity_gain * (vref[k] - velocity[k]) for k in range(3)]
    if target_acceleration is not None:
        accel = [accel[k] + target_acceleration[k] for k in range(3)]
    accel[2] += GRAVITY
    drag = p.drag_linear + p.drag_quadratic * math.sqrt(sum(x * x for x in velocity))
    thrust = [p.mass_kg * accel[k] + drag * velocity[k] for k in range(3)]
    return _limit_thrust(thrust[0], thrust[1], thrust[2], p)


def _limit_thrust(
    fx: float, fy: float, fz: float, p: QuadrotorParams
) -> tuple[float, float, float]:
    vertical = min(max(fz, 0.0), p.max_thrust_n)
    h_norm = math.hypot(fx, fy)
    h_max = min(
        vertical * math.tan(p.max_tilt_rad), math.sqrt(max(p.max_thrust_n**2 - vertical**2, 0.0))
    )
    if h_norm > h_max:
        fx, fy = fx * h_max / h_norm, fy * h_max / h_norm
    return fx, fy, vertical


def _yaw_command(p: QuadrotorParams, yaw: float, target: TrackingTarget, dt: float) -> float:
    if target.yaw is not None:
        return float(target.yaw)
    if target.yaw_rate is not None:
        return yaw + min(max(float(target.yaw_rate), -p.max_yaw_rate_rps), p.max_yaw_rate_rps) * dt
    return yaw


def _thrust_direction(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """World direction of the body z axis for ZYX Euler angles."""
    x, y, z = math.cos(roll) * math.sin(pitch), -math.sin(roll), math.cos(roll) * math.cos(pitch)
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y, z


def _roll_pitch_for(direction: Sequence[float], yaw: float) -> tuple[float, float]:
    """Roll and pitch [rad] that point the body z axis along unit ``direction`` at heading ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    x, y, z = (
        c * direction[0] + s * direction[1],
        -s * direction[0] + c * direction[1],
        direction[2],
    )
    roll = math.asin(min(max(-y, -1.0), 1.0))
    return roll, math.atan2(x, z)


def _body_rates(
    roll_pitch: tuple[float, float], euler_rates: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Body FLU angular velocity [rad/s] from ZYX Euler angle rates."""
    roll, pitch = roll_pitch
    droll, dpitch, dyaw = euler_rates
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    return droll - dyaw * sp, dpitch * cr + dyaw * sr * cp, -dpitch * sr + dyaw * cr * cp


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """[w, x, y, z] unit quaternion -> 3x3 rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> [w, x, y, z] unit quaternion with w >= 0."""
    m = np.asarray(r, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrix_to_roll_pitch_yaw(r: np.ndarray) -> tuple[float, float, float]:
    """3x3 rotation -> ZYX Euler (roll, pitch, yaw) [rad]."""
    m = np.asarray(r, dtype=float)
    roll = math.atan2(m[2, 1], m[2, 2])
    pitch = math.asin(float(np.clip(-m[2, 0], -1.0, 1.0)))
    yaw = math.atan2(m[1, 0], m[0, 0])
    return roll, pitch, yaw


def roll_pitch_yaw_to_quaternion(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX Euler (roll, pitch, yaw) [rad] -> [w, x, y, z]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def _vector3(value: object, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite (3,) vector, got {value!r}")
    return v.copy()


def _clip_tilt(
    direction: tuple[float, float, float], max_tilt: float
) -> tuple[float, float, float]:
    """Unit vector ``direction`` rotated towards up so its angle from up is at most max_tilt."""
    if direction[2] >= math.cos(max_tilt):
        return direction
    h_norm = math.hypot(direction[0], direction[1])
    if h_norm < 1e-12:
        return 0.0, 0.0, 1.0
    k = math.sin(max_tilt) / h_norm
    return direction[0] * k, direction[1] * k, math.cos(max_tilt)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
