"""The embedded vehicle's point-mass kinematics: the envelope it never leaves and the times it takes."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from twin.vehicle.kinematics import (
    ARRIVAL_TOLERANCE_M,
    Limits,
    PointMass,
    braking_speed_m_s,
    step,
    stopping_point,
)

DT_S = 0.02
LIMITS = Limits()
EPS = 1e-9


def fly(state: PointMass, target: tuple[float, float, float], max_steps: int = 20_000) -> list[PointMass]:
    """Every state from `state` until it rests on `target` (bounded)."""
    states = [state]
    for _ in range(max_steps):
        if state == PointMass(*target):
            return states
        state = step(state, target, LIMITS, DT_S)
        states.append(state)
    raise AssertionError(f"not on {target} after {max_steps} steps")


def test_a_100_m_leg_takes_14_s_from_rest_to_rest():
    states = fly(PointMass(up_m=10.0), (100.0, 0.0, 10.0))
    assert len(states) - 1 == 700  # steps of 20 ms: 4 s up to speed, 6 s at 10 m/s, 4 s braking
    assert max(s.ground_speed_m_s for s in states) == 10.0


def test_a_10_m_climb_takes_6_5_s_and_a_step():
    states = fly(PointMass(), (0.0, 0.0, 10.0))
    assert len(states) - 1 == 326  # 2.5 s at 1 m/s^2 to 2.5 m/s, 1.5 s climbing, 2.5 s braking, the last step
    assert max(s.v_up_m_s for s in states) == 2.5


def test_braking_speed_stops_exactly_on_the_target():
    assert braking_speed_m_s(0.0, 2.5, DT_S) == 0.0
    # the speed from which braking at a each step covers exactly the distance: 20 m at 2.5 m/s^2
    assert math.isclose(braking_speed_m_s(20.0, 2.5, DT_S), math.sqrt(0.025**2 + 100.0) - 0.025)


def test_stopping_point_is_the_braking_distance_ahead():
    moving = PointMass(east_m=5.0, north_m=0.0, up_m=10.0, v_east_m_s=10.0, v_up_m_s=-1.0)
    assert stopping_point(moving, LIMITS) == (25.0, 0.0, 9.5)


coordinate = st.floats(-300.0, 300.0)
altitude = st.floats(0.0, 60.0)


@settings(max_examples=60, deadline=None)
@given(
    start=st.tuples(coordinate, coordinate, altitude),
    velocity=st.tuples(st.floats(-7.0, 7.0), st.floats(-7.0, 7.0), st.floats(-1.5, 1.5)),
    target=st.tuples(coordinate, coordinate, altitude),
)
def test_flight_stays_in_the_envelope_and_arrives(start, velocity, target):
    states = fly(PointMass(*start, *velocity), target)
    for before, after in zip(states, states[1:]):
        assert after.ground_speed_m_s <= LIMITS.speed_m_s + EPS
        assert -LIMITS.descent_m_s - EPS <= after.v_up_m_s <= LIMITS.climb_m_s + EPS
        dv_east, dv_north = after.v_east_m_s - before.v_east_m_s, after.v_north_m_s - before.v_north_m_s
        horizontal_dv = math.hypot(dv_east, dv_north)
        assert horizontal_dv <= LIMITS.accel_m_s2 * DT_S + EPS
        assert abs(after.v_up_m_s - before.v_up_m_s) <= LIMITS.accel_z_m_s2 * DT_S + EPS


@settings(max_examples=60, deadline=None)
@given(distance_m=st.floats(0.01, 500.0), heading_rad=st.floats(0.0, 2.0 * math.pi))
def test_from_rest_it_overshoots_less_than_a_millimetre_and_takes_the_bang_bang_time(distance_m, heading_rad):
    target = (distance_m * math.sin(heading_rad), distance_m * math.cos(heading_rad), 10.0)
    states = fly(PointMass(up_m=10.0), target)
    assert max(s.distance_to_m(0.0, 0.0, 10.0) for s in states) <= distance_m + ARRIVAL_TOLERANCE_M
    a, v = LIMITS.accel_m_s2, LIMITS.speed_m_s
    ideal_s = 2.0 * math.sqrt(distance_m / a) if distance_m < v * v / a else distance_m / v + v / a
    assert ideal_s - EPS <= (len(states) - 1) * DT_S <= ideal_s + 0.5
