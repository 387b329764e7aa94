"""Simulated wind, as ArduPilot SITL's SIM_WIND_SPD, SIM_WIND_DIR and SIM_WIND_TURB set it.

The wind blows from `from_deg` (clockwise from north, as SIM_WIND_DIR) at `speed_m_s`, plus
turbulence: a gust on each horizontal axis, a first-order Gauss-Markov process with standard
deviation `turbulence_m_s` and a `GUST_TIME_CONSTANT_S` correlation time, drawn from a seeded
generator so that a flight can be repeated. (SITL draws its turbulence differently; the project's
own choice, of the same size.)

The position controller holds its ground-speed targets against the wind while the airframe can:
its airspeed is capped at `AIRSPEED_MAX_M_S`, so a leg into a strong wind flies slower over the
ground and a hover in a gust stronger than the cap drifts (`limit_airspeed`). In still air the cap
never binds (WPNAV_SPEED is lower), so still-air flights are unchanged.
"""

from __future__ import annotations

import math
import random

# The airframe's top airspeed: SITL's default quad frame reaches its reference speed of 15.08 m/s at
# a 45 degree lean. (ArduCopter's ANGLE_MAX of 30 degrees would cap it lower; a departure.)
AIRSPEED_MAX_M_S = 15.0
GUST_TIME_CONSTANT_S = 2.0


class WindError(ValueError):
    """A wind that cannot blow: the message names the field."""


class Wind:
    """The wind now, in ENU m/s; `advance(dt_s)` moves the turbulence on."""

    def __init__(
        self, speed_m_s: float = 0.0, from_deg: float = 180.0, turbulence_m_s: float = 0.0, seed: int = 0
    ):
        for name, value in (("speed", speed_m_s), ("direction", from_deg), ("turbulence", turbulence_m_s)):
            if not math.isfinite(value):
                raise WindError(f"wind {name} must be a finite number, got {value}")
        if speed_m_s < 0.0:
            raise WindError(f"wind speed must be 0 or more m/s, got {speed_m_s:g}")
        if turbulence_m_s < 0.0:
            raise WindError(f"wind turbulence must be 0 or more m/s, got {turbulence_m_s:g}")
        self.speed_m_s = float(speed_m_s)
        self.from_deg = float(from_deg) % 360.0
        self.turbulence_m_s = float(turbulence_m_s)
        self.seed = seed
        self._rng = random.Random(seed)
        self._gust = (0.0, 0.0)
        to_rad = math.radians(self.from_deg + 180.0)  # the wind blows towards the opposite direction
        self._steady = (self.speed_m_s * math.sin(to_rad), self.speed_m_s * math.cos(to_rad))

    @property
    def calm(self) -> bool:
        return self.speed_m_s == 0.0 and self.turbulence_m_s == 0.0

    @property
    def velocity_m_s(self) -> tuple[float, float]:
        """(east, north) m/s: where the air moves."""
        return self._steady[0] + self._gust[0], self._steady[1] + self._gust[1]

    def advance(self, dt_s: float) -> None:
        if self.turbulence_m_s == 0.0:
            return
        keep = math.exp(-dt_s / GUST_TIME_CONSTANT_S)
        spread = self.turbulence_m_s * math.sqrt(1.0 - keep * keep)
        self._gust = (
            self._gust[0] * keep + spread * self._rng.gauss(0.0, 1.0),
            self._gust[1] * keep + spread * self._rng.gauss(0.0, 1.0),
        )


def parse_wind(text: str) -> tuple[float, float, float]:
    """`SPEED,FROM_DEG[,TURB]` (m/s, the direction it comes from in deg, m/s); WindError names the field."""
    fields = [part.strip() for part in text.split(",")]
    if len(fields) not in (2, 3):
        raise WindError(f"--wind must be SPEED,FROM_DEG[,TURB] (m/s, deg, m/s), got {text!r}")
    values = []
    for name, field in zip(("speed", "direction", "turbulence"), fields):
        try:
            values.append(float(field))
        except ValueError:
            raise WindError(f"--wind {name} must be a number, got {field!r}") from None
    if len(values) == 2:
        values.append(0.0)
    speed, from_deg, turbulence = values
    try:
        Wind(speed, from_deg, turbulence)  # the same checks as the vehicle's
    except WindError as error:
        raise WindError(f"--{error}") from None
    return speed, from_deg, turbulence


def limit_airspeed(
    velocity: tuple[float, float], wind: tuple[float, float], airspeed_max_m_s: float = AIRSPEED_MAX_M_S
) -> tuple[float, float]:
    """The ground velocity nearest `velocity` whose airspeed (against `wind`) the airframe can fly."""
    air = (velocity[0] - wind[0], velocity[1] - wind[1])
    airspeed = math.hypot(*air)
    if airspeed <= airspeed_max_m_s:
        return velocity
    scale = airspeed_max_m_s / airspeed
    return wind[0] + air[0] * scale, wind[1] + air[1] * scale
