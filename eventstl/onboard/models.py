"""Robot models: how a command u moves a robot's state (x m, y m, theta rad), and its bounds.

The QP needs, per robot, the matrix B with d/dt(control point) = B u, the input bounds as box
and linear rows, and a way to turn a desired velocity into a command that respects them. The
simulators need `integrate`. Two models:

- `holonomic` (the paper's simulations): single integrator, u = (vx m/s, vy m/s, omega rad/s),
  |u_k| <= max_speed_k.
- `create2`: differential drive, u = (v m/s, omega rad/s), each wheel speed v +- omega*w/2
  (w = 0.235 m) at most 0.5 m/s. The axle centre cannot move sideways, so position CBFs act on
  a control point `look_ahead_m` ahead of the axle, whose velocity R(theta) [v, l*omega] is
  fully actuated. A goal or a separation met by that point is met by the axle up to l: the CBF
  templates add l * |grad_position h| to their margin (so a 0.5 m goal disk asks the control
  point to be within 0.5 - margin - l of the centre).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from eventstl.geometry import (
    CREATE2_MAX_WHEEL_SPEED_M_S,
    CREATE2_WHEELBASE_M,
    wheel_speeds_mm_s,
    wrap_angle,
)
from eventstl.spec.ast import RobotSpec

CREATE2_LOOK_AHEAD_M = 0.1
"""Control point ahead of the Create 2 axle, m. Smaller needs more turning for a sideways
step (omega = lateral speed / l); larger costs goal margin. 0.1 m is inside the 0.174 m body."""

HEADING_GAIN_PER_S = 3.0
"""Create 2 go-to-goal law: turn rate per rad of bearing error, 1/s."""

_IDENTITY_COLUMNS = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


class HolonomicModel:
    """Single integrator in (x, y, theta): d/dt state = u, |u_k| <= max_speed_k."""

    kind = "holonomic"
    look_ahead_m = 0.0

    def __init__(self, max_speed: tuple[float, float, float]) -> None:
        self.input_upper = np.array(max_speed, dtype=float)
        self.input_lower = -self.input_upper
        self.input_size = 3
        # No linear rows beyond the box.
        self.input_rows = np.zeros((0, 3))
        self.input_rows_lower = np.zeros(0)
        self.input_rows_upper = np.zeros(0)
        # The QP measures a deviation from the nominal command as a fraction of each bound.
        self.input_scale = self.input_upper.copy()
        self.max_speed_m_s = math.hypot(max_speed[0], max_speed[1])
        self.max_turn_rate_rad_s = float(max_speed[2])
        self._identity = np.eye(3)
        self._upper = tuple(float(limit) for limit in max_speed)

    def integrate(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The state after holding u for dt s (exact for a single integrator)."""
        x, y, theta = state
        return np.array([x + u[0] * dt, y + u[1] * dt, wrap_angle(theta + u[2] * dt)])

    def input_matrix(self, state: np.ndarray) -> np.ndarray:
        """B with d(x, y, theta)/dt = B u."""
        return self._identity

    def control_point(self, state: np.ndarray) -> np.ndarray:
        """The (x, y, theta) the CBFs act on: the robot itself."""
        return state

    def control_point_input_matrix(self, state: np.ndarray) -> np.ndarray:
        return self._identity

    def control_point_input_columns(self, theta_rad: float) -> tuple[tuple[float, ...], ...]:
        """The columns of `control_point_input_matrix` as plain floats: column k is how
        input k moves the control point's (x, y, theta)."""
        return _IDENTITY_COLUMNS

    def command_from_velocity(self, state: np.ndarray, velocity: Sequence[float]) -> np.ndarray:
        """The command closest in direction to a desired control-point velocity, within bounds.

        The planar part is scaled as a whole so the robot keeps heading where it was told.
        """
        vx, vy, vtheta = (float(v) for v in velocity)
        limit_x, limit_y, limit_theta = self._upper
        scale = 1.0
        if abs(vx) > limit_x:
            scale = limit_x / abs(vx)
        if abs(vy) > limit_y:
            scale = min(scale, limit_y / abs(vy))
        vtheta = min(max(vtheta, -limit_theta), limit_theta)
        return np.array([vx * scale, vy * scale, vtheta])

    def max_rate(self, gradient: np.ndarray, state: np.ndarray) -> float:
        """Largest d/dt of a function with this gradient over (x, y, theta) the bounds allow."""
        return float(np.abs(gradient) @ self.input_upper)

    def wheel_mm_s(self, u: np.ndarray) -> None:
        """A holonomic robot has no Create 2 wheels."""
        return None


class Create2Model:
    """Differential drive (unicycle): d/dt (x, y, theta) = (v cos theta, v sin theta, omega)."""

    kind = "create2"

    def __init__(self, look_ahead_m: float = CREATE2_LOOK_AHEAD_M) -> None:
        self.look_ahead_m = look_ahead_m
        self.half_wheelbase_m = CREATE2_WHEELBASE_M / 2.0
        self.max_wheel_speed_m_s = CREATE2_MAX_WHEEL_SPEED_M_S
        self.max_speed_m_s = CREATE2_MAX_WHEEL_SPEED_M_S
        self.max_turn_rate_rad_s = CREATE2_MAX_WHEEL_SPEED_M_S / self.half_wheelbase_m
        self.input_size = 2
        self.input_upper = np.array([self.max_speed_m_s, self.max_turn_rate_rad_s])
        self.input_lower = -self.input_upper
        # Right wheel v + omega*w/2 and left wheel v - omega*w/2, each in [-0.5, 0.5] m/s:
        # four half-planes as two two-sided rows.
        self.input_rows = np.array([[1.0, self.half_wheelbase_m], [1.0, -self.half_wheelbase_m]])
        self.input_rows_upper = np.full(2, self.max_wheel_speed_m_s)
        self.input_rows_lower = -self.input_rows_upper
        # Turning is weighed in wheel-speed units: omega * w/2 is what it costs a wheel.
        self.input_scale = np.array([1.0, 1.0 / self.half_wheelbase_m])

    def integrate(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The state after holding (v, omega) for dt s: exact along the circular arc."""
        x, y, theta = state
        v, omega = float(u[0]), float(u[1])
        turned = omega * dt
        if abs(turned) < 1e-9:
            x_new = x + v * dt * math.cos(theta + turned / 2.0)
            y_new = y + v * dt * math.sin(theta + turned / 2.0)
        else:
            radius = v / omega
            x_new = x + radius * (math.sin(theta + turned) - math.sin(theta))
            y_new = y - radius * (math.cos(theta + turned) - math.cos(theta))
        return np.array([x_new, y_new, wrap_angle(theta + turned)])

    def input_matrix(self, state: np.ndarray) -> np.ndarray:
        """B with d(x, y, theta)/dt = B (v, omega) at the axle centre."""
        theta = state[2]
        return np.array([[math.cos(theta), 0.0], [math.sin(theta), 0.0], [0.0, 1.0]])

    def control_point(self, state: np.ndarray) -> np.ndarray:
        """(x, y) of the point look_ahead_m ahead of the axle, and theta."""
        x, y, theta = state.tolist()  # floats: numpy scalar arithmetic is slower
        lead = self.look_ahead_m
        return np.array([x + lead * math.cos(theta), y + lead * math.sin(theta), theta])

    def control_point_input_matrix(self, state: np.ndarray) -> np.ndarray:
        """B with d/dt control_point = B (v, omega)."""
        return np.array(self.control_point_input_columns(float(state[2]))).T

    def control_point_input_columns(self, theta_rad: float) -> tuple[tuple[float, ...], ...]:
        """The columns of `control_point_input_matrix` at heading theta_rad as plain floats:
        how v and omega move the control point's (x, y, theta). The controller's per-tick
        form: a numpy array of six numbers costs more than they do."""
        cos_t, sin_t = math.cos(theta_rad), math.sin(theta_rad)
        lead = self.look_ahead_m
        return (cos_t, sin_t, 0.0), (-lead * sin_t, lead * cos_t, 1.0)

    def command_from_velocity(self, state: np.ndarray, velocity: Sequence[float]) -> np.ndarray:
        """Go-to-goal unicycle law for the control point, scaled into the wheel limits.

        Drives forward only (the Create 2 has no rear cliff sensors): forward speed falls with
        the cosine of the bearing error and the robot turns on the spot for goals behind it.
        A desired theta rate is added to the turn. Scaling keeps the path's curvature.
        """
        theta = float(state[2])
        speed = math.hypot(velocity[0], velocity[1])
        v = 0.0
        omega = float(velocity[2])
        if speed > 1e-9:
            bearing_error = wrap_angle(math.atan2(velocity[1], velocity[0]) - theta)
            v = speed * max(math.cos(bearing_error), 0.0)
            omega += HEADING_GAIN_PER_S * bearing_error
        wheel_load = abs(v) + abs(omega) * self.half_wheelbase_m
        if wheel_load > self.max_wheel_speed_m_s:
            scale = self.max_wheel_speed_m_s / wheel_load
            v *= scale
            omega *= scale
        return np.array([v, omega])

    def wheel_row_bounds(self, u_previous: np.ndarray, accel_m_s2: float, dt_s: float
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (m/s) on the wheel rows (right, left) of the next command: the wheel limit,
        and no further than accel * dt from the previous command's wheel speeds, so the QP
        picks a command the wheels can follow within a control period instead of jumping
        between full-speed spins and full-speed drives the wheels need 1 s to swap."""
        wheels = self.input_rows @ u_previous
        step_m_s = accel_m_s2 * dt_s
        return (np.maximum(self.input_rows_lower, wheels - step_m_s),
                np.minimum(self.input_rows_upper, wheels + step_m_s))

    def max_rate(self, gradient: np.ndarray, state: np.ndarray) -> float:
        """Largest d/dt of a function with this gradient (over the control point) the wheels allow.

        The wheel limits make a rhombus in (v, omega); a linear function peaks at a corner.
        """
        forward, turn = gradient @ self.control_point_input_matrix(state)
        return max(abs(forward) * self.max_speed_m_s, abs(turn) * self.max_turn_rate_rad_s)

    def wheel_mm_s(self, u: np.ndarray) -> tuple[int, int]:
        """(right, left) wheel speeds, integer mm/s within +-500, in Drive Direct's order,
        saturated as the driver does (geometry.wheel_speeds_mm_s: the curvature is kept)."""
        v, omega = u.tolist()
        right, left = wheel_speeds_mm_s(v, omega)
        return round(right), round(left)


RobotModel = HolonomicModel | Create2Model


def make_model(robot: RobotSpec, look_ahead_m: float = CREATE2_LOOK_AHEAD_M) -> RobotModel:
    """The model for a robot of the mission (`model:` in the mission file); `look_ahead_m` is a
    Create 2's control-point distance."""
    if robot.model == "holonomic":
        if robot.max_speed is None:
            raise ValueError(f"holonomic robot {robot.name} needs max_speed")
        return HolonomicModel(robot.max_speed)
    if robot.model == "create2":
        return Create2Model(look_ahead_m)
    raise ValueError(f"robot {robot.name}: unknown model {robot.model!r}")
