"""The legs the airframe flies: following them, take-off, touch-down, holding, landing, RTL, disarming.

A flight is a list of `_Leg`s; the physics step (`EmbeddedVehicle._physics_step`) flies the first
one with `twin.vehicle.kinematics` and `_follow_legs` moves on to the next on arrival. The modes,
the commands and the mission executor set the legs through the methods here.
"""

from __future__ import annotations

import time

from twin.vehicle import kinematics
from twin.vehicle.conventions import LAND, RTL
from twin.vehicle.kinematics import PointMass
from twin.vehicle.state import _Leg, _VehicleBase


class FlightMixin(_VehicleBase):
    """The legs of a flight and the airframe's transitions between ground and air."""

    def _follow_legs(self) -> None:
        leg = self._legs[0]
        if leg.landing:
            if self._body.up_m <= 0.0 and self._body.v_up_m_s == 0.0:
                self._touch_down()
                if self._mode in (LAND, RTL):
                    self._disarm()  # LAND and RTL disarm as soon as they are down
            return
        if len(self._legs) > 1 and self._body.distance_to_m(*leg.target) <= self.acceptance_radius_m:
            self._legs.pop(0)

    def _legs_reached(self) -> bool:
        if len(self._legs) != 1 or self._legs[0].landing:
            return False
        return self._body.distance_to_m(*self._legs[0].target) <= self.acceptance_radius_m

    def _touch_down(self) -> None:
        self._landed = True
        self._legs = []
        self._body = PointMass(self._body.east_m, self._body.north_m, 0.0)
        self._on_ground_since_s = self._time_s
        self._on_ground_since_wall_s = time.monotonic()

    def _hold(self) -> None:
        """Brake to the stopping point and hold there (LOITER, BRAKE, GUIDED entry)."""
        if not self._landed:
            self._legs = [_Leg(kinematics.stopping_point(self._body, self.limits))]

    def _landing_legs(self) -> list[_Leg]:
        return [_Leg((self._body.east_m, self._body.north_m, 0.0), landing=True)]

    def _rtl_legs(self) -> list[_Leg]:
        up_m = max(self._body.up_m, self.rtl_alt_m)
        home_e, home_n = self._home
        return [
            _Leg((self._body.east_m, self._body.north_m, up_m)),
            _Leg((home_e, home_n, up_m)),
            _Leg((home_e, home_n, 0.0), landing=True),
        ]

    def _take_off(self, up_m: float) -> None:
        self._landed = False
        self._legs = [_Leg((self._body.east_m, self._body.north_m, up_m))]

    def _disarm(self) -> None:
        self._armed = False
        if not self._landed:
            self._touch_down()  # motors stop: the vehicle is on the ground at once
        self._legs = []
