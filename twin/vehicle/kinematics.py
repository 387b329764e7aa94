"""Point-mass kinematics of a multicopter flying to position targets under speed and acceleration limits.

The embedded vehicle (`twin.vehicle`) moves with these rules, in an east-north-up (ENU) frame in
metres about its origin. Horizontal and vertical motion are integrated separately, each with its
own limits, the way ArduCopter's position controller treats them (WPNAV_SPEED, WPNAV_ACCEL,
WPNAV_SPEED_UP, WPNAV_SPEED_DN, WPNAV_ACCEL_Z).

Each step of `dt_s` the velocity moves at most `accel * dt_s` towards a desired velocity that
points at the target, with a speed no higher than the limit and no higher than the braking curve
from which the vehicle can still stop on the target. Positions then advance with the new velocity
(semi-implicit Euler). A 100 m leg at 10 m/s and 2.5 m/s^2 therefore takes 4 s to accelerate,
6 s to cruise and 4 s to brake: 14 s, as ArduCopter's stop-and-go legs do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from twin.vehicle.wind import limit_airspeed

# Within this distance of the target and slow enough to stop in one step, the vehicle is on it.
ARRIVAL_TOLERANCE_M = 1e-3


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration limits, ArduCopter defaults."""

    speed_m_s: float = 10.0  # WPNAV_SPEED: horizontal speed
    accel_m_s2: float = 2.5  # WPNAV_ACCEL: horizontal acceleration
    climb_m_s: float = 2.5  # WPNAV_SPEED_UP
    descent_m_s: float = 1.5  # WPNAV_SPEED_DN
    accel_z_m_s2: float = 1.0  # WPNAV_ACCEL_Z


@dataclass(frozen=True)
class PointMass:
    """Position (m) and velocity (m/s) in the ENU frame."""

    east_m: float = 0.0
    north_m: float = 0.0
    up_m: float = 0.0
    v_east_m_s: float = 0.0
    v_north_m_s: float = 0.0
    v_up_m_s: float = 0.0

    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.v_east_m_s, self.v_north_m_s)

    def distance_to_m(self, east_m: float, north_m: float, up_m: float) -> float:
        return math.dist((self.east_m, self.north_m, self.up_m), (east_m, north_m, up_m))

    def at_rest(self) -> PointMass:
        """The same position, velocity zero."""
        return PointMass(self.east_m, self.north_m, self.up_m)


def braking_speed_m_s(distance_m: float, accel_m_s2: float, dt_s: float) -> float:
    """The highest speed for this step from which braking at `accel_m_s2` still stops on the target.

    With semi-implicit Euler, braking from speed v covers v^2 / (2 a) + v dt / 2 after this
    step's move; solving v dt + that = distance gives the root below. The second term keeps the
    last step from overshooting.
    """
    half_step_m_s = accel_m_s2 * dt_s / 2.0
    curve_m_s = math.sqrt(half_step_m_s**2 + 2.0 * accel_m_s2 * distance_m) - half_step_m_s
    return min(curve_m_s, distance_m / dt_s)


def approach(
    position: tuple[float, ...],
    velocity: tuple[float, ...],
    target: tuple[float, ...],
    speed_limit_m_s: float,
    accel_m_s2: float,
    dt_s: float,
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """One step of `dt_s` towards `target` in any number of axes: returns (position, velocity)."""
    offset = tuple(t - p for t, p in zip(target, position))
    distance_m = math.hypot(*offset)
    max_dv_m_s = accel_m_s2 * dt_s
    if distance_m <= ARRIVAL_TOLERANCE_M and math.hypot(*velocity) <= max_dv_m_s:
        return tuple(target), tuple(0.0 for _ in target)
    speed_m_s = min(speed_limit_m_s, braking_speed_m_s(distance_m, accel_m_s2, dt_s))
    if distance_m > 0.0:
        desired = tuple(o / distance_m * speed_m_s for o in offset)
    else:
        desired = tuple(0.0 for _ in target)
    change = tuple(d - v for d, v in zip(desired, velocity))
    change_m_s = math.hypot(*change)
    if change_m_s > max_dv_m_s:
        change = tuple(c * max_dv_m_s / change_m_s for c in change)
    new_velocity = tuple(v + c for v, c in zip(velocity, change))
    new_position = tuple(p + v * dt_s for p, v in zip(position, new_velocity))
    return new_position, new_velocity


def step(
    state: PointMass,
    target: tuple[float, float, float],
    limits: Limits,
    dt_s: float,
    *,
    speed_m_s: float | None = None,
    descent_m_s: float | None = None,
    wind_m_s: tuple[float, float] | None = None,
) -> PointMass:
    """Advance `state` by `dt_s` towards `target` (east, north, up in m).

    `speed_m_s` and `descent_m_s` override the horizontal speed and the descent rate limits
    (DO_CHANGE_SPEED; the slower final descent of a landing). `wind_m_s` (east, north) caps the
    ground velocity at what the airframe's top airspeed allows against it (`twin.vehicle.wind`).
    """
    (east_m, north_m), (v_east, v_north) = approach(
        (state.east_m, state.north_m),
        (state.v_east_m_s, state.v_north_m_s),
        target[:2],
        limits.speed_m_s if speed_m_s is None else speed_m_s,
        limits.accel_m_s2,
        dt_s,
    )
    if wind_m_s is not None:
        flyable = limit_airspeed((v_east, v_north), wind_m_s)
        if flyable != (v_east, v_north):  # the wind holds the vehicle back: it moves as it can
            v_east, v_north = flyable
            east_m, north_m = state.east_m + v_east * dt_s, state.north_m + v_north * dt_s
    if target[2] >= state.up_m:
        vertical_limit_m_s = limits.climb_m_s
    else:
        vertical_limit_m_s = limits.descent_m_s if descent_m_s is None else descent_m_s
    (up_m,), (v_up,) = approach(
        (state.up_m,), (state.v_up_m_s,), (target[2],), vertical_limit_m_s, limits.accel_z_m_s2, dt_s
    )
    return PointMass(east_m, north_m, up_m, v_east, v_north, v_up)


def stopping_point(state: PointMass, limits: Limits) -> tuple[float, float, float]:
    """Where the vehicle comes to rest braking at its limits from its current velocity."""

    def ahead_m(v_m_s: float, accel_m_s2: float) -> float:
        return v_m_s * abs(v_m_s) / (2.0 * accel_m_s2)

    ground_m_s = state.ground_speed_m_s
    horizontal_m = ahead_m(ground_m_s, limits.accel_m_s2)
    scale = horizontal_m / ground_m_s if ground_m_s > 0.0 else 0.0
    return (
        state.east_m + state.v_east_m_s * scale,
        state.north_m + state.v_north_m_s * scale,
        state.up_m + ahead_m(state.v_up_m_s, limits.accel_z_m_s2),
    )
