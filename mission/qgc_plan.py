"""QGroundControl's JSON plan files (`.plan`): the mission, an inclusion fence, rally points.

The format of QGroundControl's "Plan File Format" page: `fileType: "Plan"`, a `mission` of
`SimpleItem`s whose `params` are the item's param1..param4, latitude, longitude and altitude, and
the home position as `plannedHomePosition` rather than as item 0 (where a QGC WPL 110 file keeps
it). `read_plan` gives back the very items written, latitudes and longitudes through 1e7 integers.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.geo import from_e7, to_e7
from mission.items import MissionItem

FIRMWARE_ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA  # QGC's firmwareType is MAV_AUTOPILOT
VEHICLE_QUADROTOR = mavlink.MAV_TYPE_QUADROTOR  # QGC's vehicleType is MAV_TYPE


class PlanFileError(ValueError):
    """A malformed plan file: the message names the file, the field and what was expected."""


def _item(record: MissionItem) -> dict[str, Any]:
    return {
        "type": "SimpleItem",
        "autoContinue": bool(record.autocontinue),
        "command": record.command,
        "doJumpId": record.seq,
        "frame": record.frame,
        "params": [
            record.param1,
            record.param2,
            record.param3,
            record.param4,
            from_e7(record.x),
            from_e7(record.y),
            record.z,
        ],
    }


def plan_document(
    items: list[MissionItem],
    home_alt_amsl_m: float,
    fence: list[tuple[float, float]] | None = None,
    rally: list[tuple[float, float, float]] | None = None,
    cruise_speed_m_s: float = 10.0,
) -> dict[str, Any]:
    """The plan of `items` (item 0 the home, as `build_mission` lays it out) as QGC's JSON object.

    `fence`: an inclusion polygon of (lat_deg, lon_deg) corners; `rally`: (lat_deg, lon_deg, alt_m) points.
    """
    home, *mission = items
    polygons = [] if not fence else [{"inclusion": True, "polygon": [list(p) for p in fence], "version": 1}]
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "uav-aoi-planner",
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE_ARDUPILOT,
            "vehicleType": VEHICLE_QUADROTOR,
            "cruiseSpeed": cruise_speed_m_s,
            "hoverSpeed": cruise_speed_m_s,
            "plannedHomePosition": [from_e7(home.x), from_e7(home.y), home_alt_amsl_m],
            "items": [_item(record) for record in mission],
        },
        "geoFence": {"version": 2, "circles": [], "polygons": polygons},
        "rallyPoints": {"version": 2, "points": [list(p) for p in (rally or [])]},
    }


def write_plan(path: str | Path, items: list[MissionItem], home_alt_amsl_m: float, **kwargs: Any) -> None:
    """Write `items` as a QGroundControl plan file at `path` (see `plan_document` for the rest)."""
    document = plan_document(items, home_alt_amsl_m, **kwargs)
    Path(path).write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")


def read_plan(path: str | Path) -> tuple[tuple[float, float, float], list[MissionItem]]:
    """The planned home (lat_deg, lon_deg, alt_amsl_m) and the mission items of a plan file.

    The items are numbered from 1, as they follow the home in a QGC WPL 110 file.
    """
    try:
        document = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(document, dict) or document.get("fileType") != "Plan":
        raise PlanFileError(f"{path}: field 'fileType': expected \"Plan\"")
    mission = document.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise PlanFileError(f"{path}: field 'mission.items': expected a list of mission items")
    items = []
    for seq, item in enumerate(mission["items"], start=1):
        if not isinstance(item, dict) or item.get("type") != "SimpleItem":
            raise PlanFileError(f"{path}: field 'mission.items[{seq - 1}]': expected a SimpleItem")
        p = [0.0 if v is None else float(v) for v in item["params"]]  # QGC writes NaN as null
        items.append(
            MissionItem(
                seq=seq,
                frame=int(item["frame"]),
                command=int(item["command"]),
                current=0,
                autocontinue=int(bool(item["autoContinue"])),
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                x=to_e7(p[4]),
                y=to_e7(p[5]),
                z=p[6],
            )
        )
    lat_deg, lon_deg, alt_m = (float(v) for v in mission["plannedHomePosition"])
    return (lat_deg, lon_deg, alt_m), items
