"""QGC WPL 110 mission files, the text format QGroundControl, Mission Planner and MAVProxy load.

The first line is `QGC WPL 110`; then one item a line, tab separated:
`seq current frame command param1 param2 param3 param4 x y z autocontinue`, with x and y in
degrees. x and y are written with exactly 7 decimals from the 1e7 integers and the floats in
their shortest exact form, so reading a written file gives back the very same items.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mission.geo import E7
from mission.items import MissionItem

HEADER = "QGC WPL 110"
FIELDS = (
    "seq",
    "current",
    "frame",
    "command",
    "param1",
    "param2",
    "param3",
    "param4",
    "x",
    "y",
    "z",
    "autocontinue",
)


class WplError(ValueError):
    """A malformed mission file: the message names the file, the line and what was expected."""


def _degrees_e7(value_e7: int) -> str:
    """Integer degrees * 1e7 as decimal degrees, digit for digit."""
    sign = "-" if value_e7 < 0 else ""
    whole, fraction = divmod(abs(value_e7), E7)
    return f"{sign}{whole}.{fraction:07d}"


def _line(item: MissionItem) -> str:
    fields = (
        item.seq,
        item.current,
        item.frame,
        item.command,
        repr(item.param1),
        repr(item.param2),
        repr(item.param3),
        repr(item.param4),
        _degrees_e7(item.x),
        _degrees_e7(item.y),
        repr(item.z),
        item.autocontinue,
    )
    return "\t".join(str(field) for field in fields)


def write_wpl(path: str | Path, items: list[MissionItem]) -> None:
    """Write `items` to a QGC WPL 110 file at `path`."""
    text = "\n".join([HEADER, *(_line(item) for item in items)]) + "\n"
    Path(path).write_text(text, encoding="ascii")


def _parse_line(path: str | Path, line_no: int, line: str, expected_seq: int) -> MissionItem:
    def fail(what: str) -> WplError:
        return WplError(f"{path}:{line_no}: {what}")

    fields = line.split()
    if len(fields) != len(FIELDS):
        raise fail(f"expected {len(FIELDS)} tab-separated fields ({' '.join(FIELDS)}), got {len(fields)}")
    values = dict(zip(FIELDS, fields))
    parsed: dict[str, Any] = {}  # ints and floats by field, checked above
    for name in ("seq", "current", "frame", "command", "autocontinue"):
        try:
            parsed[name] = int(values[name])
        except ValueError:
            raise fail(f"expected an integer for {name}, got {values[name]!r}") from None
    for name in ("param1", "param2", "param3", "param4", "z", "x", "y"):
        try:
            parsed[name] = float(values[name])
        except ValueError:
            raise fail(f"expected a number for {name}, got {values[name]!r}") from None
    if parsed["seq"] != expected_seq:
        raise fail(f"expected item seq {expected_seq}, got {parsed['seq']}")
    parsed["x"] = round(parsed["x"] * E7)
    parsed["y"] = round(parsed["y"] * E7)
    return MissionItem(**parsed)


def read_wpl(path: str | Path) -> list[MissionItem]:
    """The items of the QGC WPL 110 file at `path`; WplError when it is malformed.

    Blank lines and lines starting with '#' are skipped, as MAVProxy does.
    """
    lines = Path(path).read_text(encoding="utf-8", errors="replace").splitlines()
    if not lines or lines[0].strip() != HEADER:
        found = repr(lines[0].strip()) if lines else "an empty file"
        raise WplError(f"{path}:1: expected the header {HEADER!r}, got {found}")
    items: list[MissionItem] = []
    for line_no, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        items.append(_parse_line(path, line_no, line, len(items)))
    return items
