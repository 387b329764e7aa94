"""What the CLI reports in one line: the user's mistakes (exit 2) and flights that failed (exit 1)."""

from __future__ import annotations

from twin.model import InfeasibleAction
from twin.scenario import ScenarioError

EXIT_USAGE = 2
EXIT_FLIGHT = 1


class UsageError(Exception):
    """A user mistake the CLI reports in one line (exit 2)."""


# Errors that are the user's to fix: reported in one line, exit 2. Modules add theirs here.
USER_ERRORS: tuple[type[BaseException], ...] = (UsageError, ScenarioError, InfeasibleAction)


def _user_errors() -> tuple[type[BaseException], ...]:
    from mission.qgc_plan import PlanFileError
    from mission.wpl import WplError
    from planner.experiments.sweep import SpecError, SweepError
    from planner.flight.ferry import FerryTooFar
    from planner.learning.checkpoint import CheckpointError
    from planner.policies.simulate import ActionsFileError
    from planner.recording.recorder import RecorderError
    from twin.vehicle import VehicleError

    return USER_ERRORS + (
        ActionsFileError,
        RecorderError,
        VehicleError,
        WplError,
        PlanFileError,
        FerryTooFar,
        CheckpointError,
        SpecError,
        SweepError,
    )


def _flight_errors() -> tuple[type[BaseException], ...]:
    """A flight that could not be flown or finished: reported in one line, exit 1."""
    from mission.control import CommandRefused, LinkError
    from mission.protocol import MissionError
    from planner.flight.fly import FlightError
    from planner.flight.watchdog import VehicleFault

    return (LinkError, CommandRefused, MissionError, FlightError, VehicleFault)
