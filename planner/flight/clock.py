"""The flight's slot clock: a slot lasts a fixed time, and the AoI counts in seconds.

A slot of the model is a unit of time; flown, it lasts `slot_s` seconds of mission time: the next
slot starts when the vehicle is at the slot's cell and the slot time is up, so an idle slot (the
UAV hovers) lasts as long as a move. The AoI of node m in seconds over slot n is then
`A_m(n) * slot_s`, and `G * slot_s / tau` is the weighted mean AoI in seconds (eq. 7).

A flown slot may last longer (it overran: wind, a far cell) or shorter (mission mode flies its
waypoints back to back, off the clock), so the flight's AoI in seconds is taken over the slots'
flown durations: at the start of slot n node m's information is A_m(n) slots old, the last A_m(n)
slots' durations in seconds, and its mean is that age weighted by slot n's duration. With every
slot lasting `slot_s` it is the nominal `A_m(n) * slot_s` exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

WPNAV_ACCEL_M_S2 = 2.5  # ArduCopter's default WPNAV_ACCEL: the ramps at each end of a leg
SETTLING_S = 2.0  # to settle inside the arrival radius and be seen there at the telemetry rate


def default_slot_seconds(cell_size_m: float, speed_m_s: float, accel_m_s2: float = WPNAV_ACCEL_M_S2) -> float:
    """One cell at `speed_m_s` plus a settling margin: the speed-up and braking ramps (speed / accel
    in all, for a leg long enough to reach the speed) and `SETTLING_S`."""
    return cell_size_m / speed_m_s + speed_m_s / accel_m_s2 + SETTLING_S


@dataclass(frozen=True)
class AoISeconds:
    """A node's AoI in seconds over the tau slots: the mean and the peak of `A_m(n) * slot_s`."""

    mean: float
    peak: float


def aoi_seconds(
    states, weights: list[float], tau: int, slot_s: float, durations_s: list[float] | None = None
) -> tuple[dict[int, AoISeconds], float]:
    """{node m: its AoI in seconds} over slots 1..tau of `states` (s(1) .. s(tau + 1)), and the
    weighted mean AoI in seconds `sum_m lambda_m mean_m`.

    `durations_s[n - 1]`: how long slot n was flown (slots past the list, and those before slot 1
    that an initial AoI reaches back to, last `slot_s`); None: every slot `slot_s`, so the weighted
    mean is `G * slot_s / tau`."""
    flown = list(durations_s or [])[:tau]
    durations = flown + [slot_s] * (tau - len(flown))
    ends = [0.0]  # ends[n]: the end of slot n, mission seconds from slot 1's start
    for d in durations:
        ends.append(ends[-1] + d)

    def started_s(n: int) -> float:  # the start of slot n; before slot 1, nominal slots
        return ends[n - 1] if n >= 1 else (n - 1) * slot_s

    per_node = {}
    for m in range(1, len(weights) + 1):
        ages = [started_s(n) - started_s(n - s.aoi[m - 1]) for n, s in enumerate(states[:tau], start=1)]
        mean = sum(a * d for a, d in zip(ages, durations)) / ends[-1]
        per_node[m] = AoISeconds(mean=mean, peak=max(ages))
    weighted = sum(w * per_node[m].mean for m, w in enumerate(weights, start=1))
    return per_node, weighted
