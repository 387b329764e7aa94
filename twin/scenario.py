"""Scenarios: the numbers that define one instance of the paper's model (docs/model.md).

A scenario is a YAML mapping (see README, "Scenario format"), or one of the named presets of the
paper's Section IV. `load_scenario(spec)` takes either a preset name or a path to a YAML file and
returns a validated, immutable `Scenario`. Every validation failure raises `ScenarioError` naming
the file, the field and what was expected.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from twin.geodesy import geodetic_to_grid_m

# beta0 = (2^20 - 1) * 1e-6 makes e_T = 1 + dx^2 + dy^2 quanta exactly for h = c = 100 m (docs/model.md).
PAPER_BETA0 = 1.048575


class ScenarioError(ValueError):
    """A scenario that cannot be used: the message names the source, the field and what was expected."""


@dataclass(frozen=True)
class Radio:
    """Radio constants of eqs. (3)-(4)."""

    packet_bits: float = 20e6  # S: size of one status update
    bandwidth_hz: float = 1e6  # B
    noise_dbm: float = -100.0  # sigma^2 at the UAV
    beta0: float = PAPER_BETA0  # channel gain at 1 m
    quantum_mj: float = 1.0  # q = E_max / e_max: energy of one battery quantum


@dataclass(frozen=True)
class Geo:
    """Where the grid lies on the map (the scenario's optional `geo` block)."""

    origin: tuple[float, float]  # (lat_deg, lon_deg) of the centre of cell (0, 0)
    altitude_m: float | None = None  # ground altitude AMSL at the origin; None: the vehicle's home's
    heading_deg: float = 0.0  # direction of +y, clockwise from true north

    def to_dict(self) -> dict[str, Any]:
        body: dict[str, Any] = {"origin": list(self.origin)}
        if self.altitude_m is not None:
            body["altitude_m"] = self.altitude_m
        body["heading_deg"] = self.heading_deg
        return body


@dataclass(frozen=True)
class Node:
    """One ground node m."""

    cell: tuple[int, int]  # L_m, grid indices (x east, y north; rotated by geo.heading_deg)
    battery_quanta: int  # e_max,m: the battery starts full
    aoi_max: int = 50  # A_max,m
    weight: float = 1.0  # lambda_m
    position: tuple[float, float] | None = None  # (lat_deg, lon_deg) given instead of the cell
    snap_m: float | None = None  # distance from `position` to the centre of `cell`


@dataclass(frozen=True)
class Scenario:
    """One instance of the model. Cells are `(x, y)` grid indices; see docs/model.md for every rule."""

    name: str
    grid_size: int  # G: the grid is G x G cells
    cell_size_m: float  # c: side of a cell
    height_m: float  # h: flight height
    start: tuple[int, int]  # L_i
    final: tuple[int, int]  # L_f
    tau: int  # number of slots
    nodes: tuple[Node, ...]
    radio: Radio = Radio()
    initial_aoi: int = 1  # A_m(1)
    geo: Geo | None = None  # where the grid lies on the map; None: the start cell at the vehicle's home

    @property
    def num_nodes(self) -> int:
        return len(self.nodes)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as a plain mapping, the YAML format `load_scenario` reads."""
        body = self._model_dict()
        if self.geo is not None:
            body["geo"] = self.geo.to_dict()
        for k, node in enumerate(self.nodes):
            if node.position is not None:  # as the file gave it; loading snaps it to the same cell
                rest = {key: v for key, v in body["nodes"][k].items() if key != "cell"}
                body["nodes"][k] = {"position": list(node.position), **rest}
        return body

    def _model_dict(self) -> dict[str, Any]:
        """The numbers of the model alone: cells, not where the grid lies on the map."""
        return {
            "name": self.name,
            "grid_size": self.grid_size,
            "cell_size_m": self.cell_size_m,
            "height_m": self.height_m,
            "start": list(self.start),
            "final": list(self.final),
            "tau": self.tau,
            "initial_aoi": self.initial_aoi,
            "radio": dataclasses.asdict(self.radio),
            "nodes": [
                {
                    "cell": list(n.cell),
                    "battery_quanta": n.battery_quanta,
                    "aoi_max": n.aoi_max,
                    "weight": n.weight,
                }
                for n in self.nodes
            ],
        }

    def to_yaml(self) -> str:
        return yaml.dump(self.to_dict(), Dumper=_FlowListDumper, sort_keys=False)

    def content_hash(self) -> str:
        """SHA-256 of everything but the name: two scenarios with the same numbers share it."""
        body = self._model_dict()  # a geo block moves the grid, not the model: checkpoints still match
        body.pop("name")
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


class _FlowListDumper(yaml.SafeDumper):
    """Cells as `[x, y]`, mappings in block style."""


_FlowListDumper.add_representer(
    list,
    lambda dumper, data: dumper.represent_sequence(
        "tag:yaml.org,2002:seq", data, flow_style=not any(isinstance(v, dict) for v in data)
    ),
)


# ---------------------------------------------------------------------------------------------
# Validation

_TOP_KEYS = {
    "name",
    "grid_size",
    "cell_size_m",
    "height_m",
    "start",
    "final",
    "tau",
    "nodes",
    "radio",
    "initial_aoi",
    "geo",
}
_REQUIRED = {"grid_size", "cell_size_m", "height_m", "start", "final", "tau", "nodes"}
_NODE_KEYS = {"cell", "position", "battery_quanta", "aoi_max", "weight"}
_GEO_KEYS = {"origin", "altitude_m", "heading_deg"}
_RADIO_KEYS = {f.name for f in dataclasses.fields(Radio)}


class FieldChecker:
    """Builds the one-line errors of a file's fields: "SOURCE: field 'x': expected ..., got ..."."""

    error: type[ValueError] = ScenarioError

    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str, expected: str, got: Any = dataclasses.MISSING) -> ValueError:
        got_text = "" if got is dataclasses.MISSING else f", got {got!r}"
        return self.error(f"{self.source}: field '{field}': expected {expected}{got_text}")

    def integer(self, value: Any, field: str, minimum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(field, "an integer", value)
        if minimum is not None and value < minimum:
            raise self.fail(field, f"an integer >= {minimum}", value)
        return value

    def number(self, value: Any, field: str, positive: bool = False) -> float:
        if isinstance(value, str):  # PyYAML reads 2.0e6 (no exponent sign) as a string
            try:
                value = float(value)
            except ValueError:
                raise self.fail(field, "a finite number", value) from None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(field, "a finite number", value)
        if positive and value <= 0:
            raise self.fail(field, "a number > 0", value)
        return float(value)

    def cell(self, value: Any, field: str, grid_size: int) -> tuple[int, int]:
        if (
            not isinstance(value, (list, tuple))
            or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, int) for v in value)
        ):
            raise self.fail(field, "a cell [x, y] of two integers", value)
        x, y = value
        if not (0 <= x < grid_size and 0 <= y < grid_size):
            raise self.fail(
                field,
                f"a cell inside the {grid_size} x {grid_size} grid (indices 0..{grid_size - 1})",
                list(value),
            )
        return (x, y)

    def lat_lon(self, value: Any, field: str) -> tuple[float, float]:
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise self.fail(field, "a position [LAT, LON] in degrees", value)
        lat_deg = self.number(value[0], f"{field}[0]")
        lon_deg = self.number(value[1], f"{field}[1]")
        if not -90.0 <= lat_deg <= 90.0:
            raise self.fail(f"{field}[0]", "a latitude in [-90, 90] degrees", value[0])
        if not -180.0 <= lon_deg <= 180.0:
            raise self.fail(f"{field}[1]", "a longitude in [-180, 180] degrees", value[1])
        return lat_deg, lon_deg

    def keys(self, mapping: Any, allowed: set[str], field: str, required: Collection[str] = frozenset()):
        if not isinstance(mapping, dict):
            raise self.fail(field or "(top level)", "a mapping", mapping)
        for key in mapping:
            if key not in allowed:
                where = f"{field}.{key}" if field else str(key)
                raise self.fail(where, f"one of the known keys {sorted(allowed)} (unknown key)")
        for key in sorted(required):
            if key not in mapping:
                where = f"{field}.{key}" if field else key
                raise self.fail(where, "a value (required field is missing)")


def _geo(check: FieldChecker, data: Any) -> Geo:
    check.keys(data, _GEO_KEYS, "geo", {"origin"})
    origin = check.lat_lon(data["origin"], "geo.origin")
    altitude_m = (
        None if data.get("altitude_m") is None else check.number(data["altitude_m"], "geo.altitude_m")
    )
    heading_deg = check.number(data.get("heading_deg", 0.0), "geo.heading_deg")
    return Geo(origin=origin, altitude_m=altitude_m, heading_deg=heading_deg)


def _snap(
    check: FieldChecker,
    field: str,
    position: tuple[float, float],
    geo: Geo,
    grid_size: int,
    cell_size_m: float,
) -> tuple[tuple[int, int], float]:
    """The cell whose centre is nearest to `position`, and the distance to it; refused beyond half a
    cell diagonal (the position is off the grid)."""
    x_m, y_m = geodetic_to_grid_m(*position, *geo.origin, geo.altitude_m or 0.0, geo.heading_deg)
    cell = tuple(min(max(round(v / cell_size_m), 0), grid_size - 1) for v in (x_m, y_m))
    snap_m = math.hypot(x_m - cell[0] * cell_size_m, y_m - cell[1] * cell_size_m)
    if snap_m > cell_size_m * math.sqrt(2) / 2:
        raise check.fail(
            field,
            f"a position on the {grid_size} x {grid_size} grid of {cell_size_m:g} m cells "
            f"(it is {x_m:.1f} m along x and {y_m:.1f} m along y from the origin, {snap_m:.1f} m "
            f"from the nearest cell centre {list(cell)}, more than half a cell diagonal)",
            list(position),
        )
    return (int(cell[0]), int(cell[1])), snap_m


def scenario_from_dict(data: Any, source: str = "<scenario>", name: str | None = None) -> Scenario:
    """Validate a mapping in the YAML format and build the `Scenario`."""
    check = FieldChecker(source)
    check.keys(data, _TOP_KEYS, "", _REQUIRED)
    grid_size = check.integer(data["grid_size"], "grid_size", minimum=1)
    cell_size_m = check.number(data["cell_size_m"], "cell_size_m", positive=True)
    height_m = check.number(data["height_m"], "height_m", positive=True)
    start = check.cell(data["start"], "start", grid_size)
    final = check.cell(data["final"], "final", grid_size)
    tau = check.integer(data["tau"], "tau", minimum=1)
    distance = abs(final[0] - start[0]) + abs(final[1] - start[1])
    if distance > tau:
        raise check.fail(
            "tau",
            f"at least {distance} slots, the Manhattan distance from start "
            f"{list(start)} to final {list(final)} (the UAV could never arrive)",
            tau,
        )
    initial_aoi = check.integer(data.get("initial_aoi", 1), "initial_aoi", minimum=1)
    geo = None if data.get("geo") is None else _geo(check, data["geo"])

    radio_data = data.get("radio", {})
    check.keys(radio_data, _RADIO_KEYS, "radio")
    radio_values = {}
    for key in _RADIO_KEYS:
        if key in radio_data:
            radio_values[key] = check.number(radio_data[key], f"radio.{key}", positive=key != "noise_dbm")
    radio = Radio(**radio_values)

    nodes_data = data["nodes"]
    if not isinstance(nodes_data, list) or not nodes_data:
        raise check.fail("nodes", "a non-empty list of nodes", nodes_data)
    weights_given = ["weight" in n for n in nodes_data if isinstance(n, dict)]
    if any(weights_given) and not all(weights_given):
        raise check.fail("nodes", "a weight on every node or on none (then lambda = 1/M)")
    nodes = []
    for i, node_data in enumerate(nodes_data):
        field = f"nodes[{i}]"
        check.keys(node_data, _NODE_KEYS, field, {"battery_quanta"})
        if ("cell" in node_data) == ("position" in node_data):
            raise check.fail(field, "either a cell [x, y] or a position [LAT, LON], not both or neither")
        position, snap_m = None, None
        if "cell" in node_data:
            cell = check.cell(node_data["cell"], f"{field}.cell", grid_size)
        elif geo is None:
            raise check.fail(
                f"{field}.position", "a geo block with the grid's origin to place it (none given)"
            )
        else:
            position = check.lat_lon(node_data["position"], f"{field}.position")
            cell, snap_m = _snap(check, f"{field}.position", position, geo, grid_size, cell_size_m)
        battery = node_data["battery_quanta"]
        if isinstance(battery, int) and not isinstance(battery, bool) and battery < 0:
            raise check.fail(
                f"{field}.battery_quanta", "a battery of 0 quanta or more (negative battery)", battery
            )
        battery = check.integer(battery, f"{field}.battery_quanta", minimum=0)
        aoi_max = check.integer(node_data.get("aoi_max", 50), f"{field}.aoi_max", minimum=1)
        if initial_aoi > aoi_max:
            raise check.fail(f"{field}.aoi_max", f"at least initial_aoi = {initial_aoi}", aoi_max)
        weight = node_data.get("weight", 1.0 / len(nodes_data))
        weight = check.number(weight, f"{field}.weight")
        if weight <= 0:
            raise check.fail(f"{field}.weight", "a weight > 0 (weights must be positive)", weight)
        nodes.append(
            Node(
                cell=cell,
                battery_quanta=battery,
                aoi_max=aoi_max,
                weight=weight,
                position=position,
                snap_m=snap_m,
            )
        )

    scenario_name = data.get("name", name if name is not None else Path(source).stem)
    if not isinstance(scenario_name, str) or not scenario_name:
        raise check.fail("name", "a non-empty string", scenario_name)
    return Scenario(
        name=scenario_name,
        grid_size=grid_size,
        cell_size_m=cell_size_m,
        height_m=height_m,
        start=start,
        final=final,
        tau=tau,
        nodes=tuple(nodes),
        radio=radio,
        initial_aoi=initial_aoi,
        geo=geo,
    )


# ---------------------------------------------------------------------------------------------
# The paper's scenarios (Section IV and docs/model.md's table)


def _paper(name: str, cells: list[tuple[int, int]], tau: int, battery_quanta: int) -> Scenario:
    m = len(cells)
    return Scenario(
        name=name,
        grid_size=11,
        cell_size_m=100.0,
        height_m=100.0,
        start=(0, 5),
        final=(10, 5),
        tau=tau,
        nodes=tuple(Node(cell=c, battery_quanta=battery_quanta, aoi_max=50, weight=1.0 / m) for c in cells),
    )


def _build_presets() -> dict[str, Scenario]:
    presets: dict[str, Scenario] = {}

    def add(s: Scenario) -> None:
        presets[s.name] = s

    for y in range(5, 11):
        add(_paper(f"paper-1-y{y}", [(5, y)], tau=10, battery_quanta=26))
    add(_paper("paper-2", [(2, 10), (8, 10)], tau=16, battery_quanta=5))
    three = [(5, 10), (0, 0), (0, 10)]
    for k in range(11):
        add(_paper(f"paper-3-e{2**k}", three, tau=100, battery_quanta=2**k))
    for tau in range(10, 101, 10):
        add(_paper(f"paper-4-tau{tau}", three, tau=tau, battery_quanta=100))
    for k in range(5):
        add(
            _paper(f"paper-5-k{k}", [(5, 6 + k), (4 - k, 4 - k), (6 + k, 4 - k)], tau=100, battery_quanta=100)
        )
    return presets


PRESETS: dict[str, Scenario] = _build_presets()
DEFAULT_SCENARIO = "paper-2"


def load_scenario(spec: str | Path | Scenario) -> Scenario:
    """A preset name, or a path to a YAML scenario file, as a validated `Scenario`."""
    if isinstance(spec, Scenario):
        return spec
    text = str(spec)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if not path.exists():
        raise ScenarioError(
            f"{text}: not a preset name and no such file (`planner scenarios` lists the presets)"
        )
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot be read: {exc.strerror}") from None
    return scenario_from_dict(data, source=str(path), name=path.stem)
