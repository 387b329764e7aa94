"""Rerun recordings of flights, evaluations and training runs (README, "Recordings").

A `Recorder` is a thin layer that the flight, evaluation and training loops call, never the other
way round: one `log_*` method per kind of thing shown, styling logged once as static data, and the
default blueprint of each kind of recording (`KINDS`) built in one place (`blueprint`). Each
recorder owns its own `rr.RecordingStream`, so several recordings can coexist in one process.

Positions are metres along the grid's axes (east and north unless a scenario's `geo` block turns
the grid; mission/geo.py): cell (i, j) has its centre at (c*i, c*j), the UAV
flies at z = h and the nodes sit at z = 0 (docs/model.md, Geometry). Line and marker sizes are
fractions of the cell size c, so a map reads the same at any grid scale. Once a flight knows where
its grid lies (`log_map`), the `geo/` entities hold the same map as latitude and longitude.

Entity paths (stable):

| path | what | when |
| --- | --- | --- |
| `world/grid` | cell boundaries, `LineStrips3D` | static |
| `world/nodes` | ground nodes, labelled `Points3D` | static |
| `world/start`, `world/final` | L_i and L_f, `Boxes3D` | static |
| `scenario`, `policy` | the scenario YAML, the policy and checkpoint, `TextDocument` | static |
| `world/uav` | the twin's cell centre at height h, `Points3D` | per slot |
| `world/vehicle` | the vehicle's reported position along the grid's axes, `Points3D` | per slot, flights |
| `world/trajectory` | the UAV's cells so far, `LineStrips3D` | per slot |
| `world/schedule` | link UAV to the node scheduled in the slot, `LineStrips3D` | per slot |
| `world/updates` | every scheduled update so far, a link from where it was sent, `LineStrips3D` | per slot |
| `geo/grid`, `geo/nodes`, `geo/route` | cells, nodes, planned route, lat/lon | static, flights |
| `geo/vehicle`, `geo/track` | the vehicle's reported position, its track, lat/lon | per slot, flights |
| `aoi/node_<m>`, `battery/node_<m>` | A_m(n) and e_m(n) in quanta, `Scalars` | per slot |
| `aoi_s/node_<m>` | A_m(n) * slot length: the AoI in seconds (slot clock), `Scalars` | per slot, flights |
| `uav/slack` | t_u(n), slots to spare, `Scalars` | per slot |
| `vehicle/battery_pct` | the vehicle's reported battery, `Scalars` | per slot, flights |
| `cost/slot`, `cost/sum_aoi` | c(n) and G up to slot n, `Scalars` | per slot |
| `events` | schedules, refusals, late slots, MAVLink commands and acks, `TextLog` | any time |
| `train/loss`, `train/greedy_sum_aoi`, `train/epsilon` | training curves, `Scalars` | per step |
| `train/best_known_sum_aoi` | the best known G the run measures itself against, `Scalars` | per step |
| `train/lower_bound_sum_aoi` | a lower bound on G, only when one is given, `Scalars` | per step |

Timelines: `slot` (sequence, n), `mission_time` (duration, seconds since take-off, when known),
`step` (sequence, training steps).
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb
import yaml

from mission.geo import GeoOrigin, grid_m_to_geodetic
from twin.model import Model, State
from twin.scenario import Scenario

SLOT = "slot"
MISSION_TIME = "mission_time"
STEP = "step"

LEVELS = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")

NODE_COLORS = (
    (230, 85, 13),
    (49, 130, 189),
    (49, 163, 84),
    (117, 107, 177),
    (214, 39, 40),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
    (127, 127, 127),
)
# Bright on the viewer's dark background; the trajectory's gold is used by nothing else, so a
# screenshot can find it (tests/test_render.py).
UAV_COLOR = (250, 250, 250)
TRAJECTORY_COLOR = (255, 200, 0)
VEHICLE_COLOR = (255, 0, 255)
ROUTE_COLOR = (90, 160, 255)
GRID_COLOR = (150, 150, 150)
START_COLOR = (44, 160, 44)
FINAL_COLOR = (214, 39, 40)

# Sizes as fractions of the cell size c: visible from a camera that frames the whole grid.
GRID_RADIUS_CELLS = 1 / 120
TRAJECTORY_RADIUS_CELLS = 1 / 25
SCHEDULE_RADIUS_CELLS = 1 / 40
UPDATES_RADIUS_CELLS = 1 / 50
NODE_RADIUS_CELLS = 1 / 6
UAV_RADIUS_CELLS = 1 / 7
VEHICLE_RADIUS_CELLS = 1 / 12
# The geographic map is zoomed out further (the grid in ~300 points): its lines are wider, the
# planned route wider still so that it shows around the track flown over it.
GEO_ROUTE_RADIUS_CELLS = 1 / 8
GEO_TRACK_RADIUS_CELLS = 1 / 16
GEO_VEHICLE_RADIUS_CELLS = 1 / 8

SLOTS_PER_S = 200.0  # playback speed on the slot timeline
TRAINING_STEPS_PER_S = 20_000.0  # on the step timeline (environment steps)

KINDS = ("flight", "episode", "training")  # a flight; an evaluation or simulation; a training run


class RecorderError(RuntimeError):
    """A recording that cannot be made: the message says why and what to do instead."""


def node_color(node: int) -> tuple[int, int, int]:
    """The colour of node m (1-based) on the map and in the AoI and battery plots."""
    return NODE_COLORS[(node - 1) % len(NODE_COLORS)]


def map_view(scenario: Scenario) -> rrb.Spatial3DView:
    """The grid seen from above, slightly from its -y side (+y up, +x right), framing all cells."""
    c, g = scenario.cell_size_m, scenario.grid_size
    centre_m = c * (g - 1) / 2
    span_m = c * g
    return rrb.Spatial3DView(
        origin="world",
        name="map",
        line_grid=False,  # the cells are drawn; the viewer's own infinite grid only adds noise
        eye_controls=rrb.EyeControls3D(
            kind=rrb.Eye3DKind.Orbital,
            position=(centre_m, centre_m - 0.25 * span_m, 1.1 * span_m),
            look_target=(centre_m, centre_m, 0.0),
            eye_up=(0.0, 0.0, 1.0),
        ),
    )


def geo_map_zoom(scenario: Scenario, panel_px: float = 360.0) -> float:
    """The OpenStreetMap zoom level at which the grid spans about `panel_px` points of a map view."""
    geo = scenario.geo
    lat_deg = geo.origin[0] if geo is not None else 45.0  # no geo block: the vehicle's home decides
    turn = math.radians(geo.heading_deg if geo is not None else 0.0)
    extent = abs(math.cos(turn)) + abs(math.sin(turn))  # a turned square's bounding box, in sides
    metres_per_px_at_zoom_0 = 156543.03392 * math.cos(math.radians(lat_deg))
    span_m = 1.3 * extent * scenario.cell_size_m * scenario.grid_size
    return math.log2(metres_per_px_at_zoom_0 * panel_px / span_m)


def _series(origin: str, name: str, contents: list[str] | None = None) -> rrb.TimeSeriesView:
    # The whole timeline in view: the viewer would otherwise frame only the time around its cursor.
    whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    return rrb.TimeSeriesView(
        origin=origin, contents=contents or "$origin/**", name=name, axis_x=rrb.TimeAxis(view_range=whole)
    )


def _documents() -> list[rrb.TextDocumentView]:
    # One text document per view: the viewer shows only one at a time.
    return [
        rrb.TextDocumentView(origin="scenario", name="scenario"),
        rrb.TextDocumentView(origin="policy", name="policy"),
    ]


def _layout(kind: str, scenario: Scenario) -> rrb.Container:
    aoi = _series("aoi", "AoI")
    battery = _series("battery", "battery (quanta)")
    cost = _series("cost", "cost")
    slack = _series("uav", "slack")
    if kind == "training":
        return rrb.Vertical(
            _series(
                "train",
                "G: greedy policy, best known, lower bound",
                ["$origin/greedy_sum_aoi", "$origin/best_known_sum_aoi", "$origin/lower_bound_sum_aoi"],
            ),
            rrb.Horizontal(
                _series("train/loss", "TD loss"), _series("train/epsilon", "epsilon"), rrb.Tabs(*_documents())
            ),
            row_shares=[3, 2],
        )
    if kind == "episode":
        return rrb.Horizontal(
            map_view(scenario),
            rrb.Vertical(
                aoi,
                rrb.Tabs(
                    battery, cost, slack, rrb.TextLogView(origin="events", name="events"), *_documents()
                ),
            ),
            column_shares=[3, 2],
        )
    return rrb.Horizontal(
        rrb.Vertical(map_view(scenario), rrb.TextLogView(origin="events", name="events"), row_shares=[3, 1]),
        rrb.Vertical(
            rrb.MapView(origin="geo", name="geographic map", zoom=geo_map_zoom(scenario)),
            aoi,
            rrb.Tabs(
                battery,
                _series("aoi_s", "AoI (s)"),
                cost,
                slack,
                _series("vehicle", "vehicle"),
                *_documents(),
            ),
        ),
        column_shares=[3, 2],
    )


def blueprint(kind: str, scenario: Scenario) -> rrb.Blueprint:
    """The layout a recording of `kind` opens on: a flight on the map, the events and the AoI; an
    episode (evaluation or simulation) on the map and the AoI; a training run on its curves."""
    if kind not in KINDS:
        raise ValueError(f"recording kind {kind!r} is not one of {' '.join(KINDS)}")
    return rrb.Blueprint(
        _layout(kind, scenario),
        # Side panels folded: the views get the window; the viewer's buttons open them again.
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # The viewer plays a file from its start when it opens: fast enough that it shows the end
        # (the whole trajectory, all updates) by the time anyone looks; the timeline still scrubs.
        rrb.TimePanel(
            state="collapsed",
            timeline=STEP if kind == "training" else SLOT,
            fps=TRAINING_STEPS_PER_S if kind == "training" else SLOTS_PER_S,
        ),
    )


def _viewer_executable() -> str | None:
    """The `rerun` viewer installed beside this interpreter, if any (else PATH decides)."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else None


class Recorder:
    """Writes one rerun recording of a mission (or a training run) of `model`'s scenario.

    `path`: the `.rrd` file to write; `spawn`: also stream to a newly spawned viewer. At least one
    of the two is required. `kind` (one of `KINDS`) picks the layout the recording opens on.
    `policy` and `checkpoint` are recorded as a static text document.
    """

    def __init__(
        self,
        model: Model,
        *,
        path: str | Path | None = None,
        spawn: bool = False,
        kind: str = "episode",
        policy: str = "",
        checkpoint: str | None = None,
        application_id: str = "uav-aoi-planner",
    ):
        layout = blueprint(kind, model.scenario)
        if path is None and not spawn:
            raise RecorderError("a recording needs a file to write or a viewer to spawn")
        if (
            spawn
            and sys.platform.startswith("linux")
            and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        ):
            raise RecorderError(
                "cannot open a rerun viewer here: no display (DISPLAY and "
                "WAYLAND_DISPLAY are unset); record to a file and open it "
                "with `rerun FILE` where a display is available"
            )
        self.model = model
        self.path = Path(path) if path is not None else None
        scenario = model.scenario
        self._cell_m = scenario.cell_size_m
        self._height_m = scenario.height_m
        self._slot = 0  # events before the first slot (pre-flight) go at slot 0
        self._mission_time_s: float | None = None
        self._trajectory: list[tuple[float, float, float]] = []
        self._updates: list[tuple[list[tuple[float, float, float]], tuple[int, int, int]]] = []
        self._origin: GeoOrigin | None = None  # set by log_map: where the grid lies on the Earth
        self._track: list[tuple[float, float]] = []
        self._linked = False
        self._arrived = False
        self._styled: set[str] = set()
        self._closed = False

        sinks = []
        if self.path is not None:
            try:  # fail here, in one line, rather than inside rerun's writer thread
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self.path.open("wb").close()
            except OSError as exc:
                raise RecorderError(f"{self.path}: cannot write the recording: {exc.strerror}") from None
            sinks.append(rr.FileSink(str(self.path)))
        self.rec = rr.RecordingStream(application_id)
        self.rec.set_log_time_enabled(False)  # the slot, mission_time and step timelines suffice
        if spawn:
            rr.spawn(connect=False, recording=self.rec, executable_path=_viewer_executable())
            sinks.append(rr.GrpcSink())
        self.rec.set_sinks(*sinks, default_blueprint=layout)
        self.rec.send_recording_name(f"{scenario.name} {policy}".strip())
        self._log_static(policy, checkpoint)

    # --- positions ------------------------------------------------------------------------------
    def cell_position_m(self, cell: tuple[int, int], z_m: float) -> tuple[float, float, float]:
        """ENU position of the centre of `cell` at height `z_m`."""
        return (self._cell_m * cell[0], self._cell_m * cell[1], z_m)

    def _uav_m(self, cell: tuple[int, int]) -> tuple[float, float, float]:
        return self.cell_position_m(cell, self._height_m)

    def _node_m(self, node: int) -> tuple[float, float, float]:
        return self.cell_position_m(self.model.scenario.nodes[node - 1].cell, 0.0)

    # --- time -----------------------------------------------------------------------------------
    def _set_slot_time(self, slot: int, mission_time_s: float | None) -> None:
        # Set every time explicitly: another thread may log events between the loop's slots.
        self.rec.reset_time()
        self.rec.set_time(SLOT, sequence=slot)
        if mission_time_s is not None:
            self.rec.set_time(MISSION_TIME, duration=mission_time_s)

    def _scalar(self, entity: str, value: float) -> None:
        self.rec.log(entity, rr.Scalars(float(value)))

    # --- static ---------------------------------------------------------------------------------
    def _log_static(self, policy: str, checkpoint: str | None) -> None:
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # the grid's x, y; z up
        self._log_grid()
        self._log_nodes()
        self._log_cells()
        self._log_documents(policy, checkpoint)
        self._log_styles()

    def _grid_strips_m(self) -> list[list[tuple[float, float]]]:
        """The cell boundaries as (x_m, y_m) segments along the grid's axes: half a cell off the centres."""
        g, c = self.model.grid_size, self._cell_m
        lo, hi = -c / 2, c * (g - 0.5)
        edges = [c * (k - 0.5) for k in range(g + 1)]
        return [[(x, lo), (x, hi)] for x in edges] + [[(lo, y), (hi, y)] for y in edges]

    def _log_grid(self) -> None:
        strips = [[(x, y, 0.0) for x, y in strip] for strip in self._grid_strips_m()]
        radius_m = self._cell_m * GRID_RADIUS_CELLS
        self.rec.log("world/grid", rr.LineStrips3D(strips, colors=GRID_COLOR, radii=radius_m), static=True)

    def _log_nodes(self) -> None:
        m = self.model.num_nodes
        self.rec.log(
            "world/nodes",
            rr.Points3D(
                [self._node_m(k) for k in range(1, m + 1)],
                colors=[node_color(k) for k in range(1, m + 1)],
                labels=[f"node {k}" for k in range(1, m + 1)],
                radii=self._cell_m * NODE_RADIUS_CELLS,
                show_labels=True,
            ),
            static=True,
        )

    def _log_cells(self) -> None:
        s = self.model.scenario
        half_m = (0.45 * self._cell_m, 0.45 * self._cell_m, 0.0)
        for entity, cell, label, color in (
            ("world/start", s.start, "start L_i", START_COLOR),
            ("world/final", s.final, "final L_f", FINAL_COLOR),
        ):
            self.rec.log(
                entity,
                rr.Boxes3D(
                    centers=[self.cell_position_m(cell, 0.0)], half_sizes=[half_m], colors=color, labels=label
                ),
                static=True,
            )

    def _log_documents(self, policy: str, checkpoint: str | None) -> None:
        self.rec.log("scenario", rr.TextDocument(self.model.scenario.to_yaml()), static=True)
        text = yaml.safe_dump({"policy": policy, "checkpoint": checkpoint}, sort_keys=False)
        self.rec.log("policy", rr.TextDocument(text), static=True)

    def _log_styles(self) -> None:
        # Static styling: per-slot rows then carry positions and values only.
        c = self._cell_m
        self.rec.log(
            "world/uav",
            rr.Points3D.from_fields(
                colors=UAV_COLOR, radii=c * UAV_RADIUS_CELLS, labels="UAV", show_labels=True
            ),
            static=True,
        )
        self.rec.log(
            "world/trajectory",
            rr.LineStrips3D.from_fields(colors=TRAJECTORY_COLOR, radii=c * TRAJECTORY_RADIUS_CELLS),
            static=True,
        )
        self.rec.log(
            "world/schedule", rr.LineStrips3D.from_fields(radii=c * SCHEDULE_RADIUS_CELLS), static=True
        )
        self.rec.log(
            "world/updates", rr.LineStrips3D.from_fields(radii=c * UPDATES_RADIUS_CELLS), static=True
        )
        for k in range(1, self.model.num_nodes + 1):
            style = rr.SeriesLines(names=f"node {k}", colors=node_color(k))
            self.rec.log(f"aoi/node_{k}", style, static=True)
            self.rec.log(f"battery/node_{k}", style, static=True)
        self._log_series_names((("uav/slack", "slack (slots)"), ("cost/slot", "c(n)"), ("cost/sum_aoi", "G")))

    def _log_series_names(self, names: tuple[tuple[str, str], ...]) -> None:
        for entity, name in names:
            self.rec.log(entity, rr.SeriesLines(names=name), static=True)

    def _style_once(self, group: str) -> None:
        """Static styling of the vehicle or training entities, once, when a recording has them."""
        if group in self._styled:
            return
        self._styled.add(group)
        if group == "vehicle":
            self.rec.log(
                "world/vehicle",
                rr.Points3D.from_fields(
                    colors=VEHICLE_COLOR,
                    radii=self._cell_m * VEHICLE_RADIUS_CELLS,
                    labels="vehicle",
                    show_labels=False,  # it sits on the UAV: two labels there would garble "UAV"
                ),
                static=True,
            )
            self._log_series_names((("vehicle/battery_pct", "battery %"),))
        else:
            self._log_series_names(
                (
                    ("train/loss", "TD loss"),
                    ("train/epsilon", "epsilon"),
                )
            )
            for entity, name, color in (
                ("train/greedy_sum_aoi", "greedy G", TRAJECTORY_COLOR),
                ("train/best_known_sum_aoi", "best known G", ROUTE_COLOR),
                ("train/lower_bound_sum_aoi", "lower bound on G", START_COLOR),
            ):
                self.rec.log(entity, rr.SeriesLines(names=name, colors=color), static=True)

    # --- the map --------------------------------------------------------------------------------
    def log_map(self, origin: GeoOrigin, actions: list[int]) -> None:
        """Place the grid on the Earth: cell (0, 0) centred on `origin`, its +y axis at the origin's
        heading. Logs the cells, the nodes
        and the route that `actions` plan (L_u(1) up to the arrival at L_f) as latitude and
        longitude; from then on every reported vehicle position also extends `geo/track`."""
        self._origin = origin
        c = self._cell_m

        def lat_lon(x_m: float, y_m: float) -> tuple[float, float]:
            return grid_m_to_geodetic(x_m, y_m, origin)

        grid = [[lat_lon(*p) for p in strip] for strip in self._grid_strips_m()]
        self.rec.log(
            "geo/grid",
            rr.GeoLineStrings(lat_lon=grid, colors=GRID_COLOR, radii=rr.Radius.ui_points(1.0)),
            static=True,
        )
        m = self.model.num_nodes
        self.rec.log(
            "geo/nodes",
            rr.GeoPoints(
                lat_lon=[lat_lon(*self._node_m(k)[:2]) for k in range(1, m + 1)],
                colors=[node_color(k) for k in range(1, m + 1)],
                radii=c * NODE_RADIUS_CELLS,
            ),
            static=True,
        )
        states, _ = self.model.rollout(self.model.complete(list(actions)))
        arrival = next((k for k, s in enumerate(states) if self.model.arrived(s)), len(states) - 1)
        route = [lat_lon(*self.cell_position_m(s.cell, 0.0)[:2]) for s in states[: arrival + 1]]
        self.rec.log(
            "geo/route",
            rr.GeoLineStrings(lat_lon=[route], colors=ROUTE_COLOR, radii=c * GEO_ROUTE_RADIUS_CELLS),
            static=True,
        )
        self.rec.log(
            "geo/vehicle",
            rr.GeoPoints.from_fields(colors=VEHICLE_COLOR, radii=c * GEO_VEHICLE_RADIUS_CELLS),
            static=True,
        )
        self.rec.log(
            "geo/track",
            rr.GeoLineStrings.from_fields(colors=TRAJECTORY_COLOR, radii=c * GEO_TRACK_RADIUS_CELLS),
            static=True,
        )

    # --- per slot -------------------------------------------------------------------------------
    def _log_position(self, cell: tuple[int, int], vehicle_enu_m: tuple[float, float, float] | None) -> None:
        uav_m = self._uav_m(cell)
        self._trajectory.append(uav_m)
        self.rec.log("world/uav", rr.Points3D([uav_m]))
        self.rec.log("world/trajectory", rr.LineStrips3D([self._trajectory]))
        if vehicle_enu_m is not None:
            self._style_once("vehicle")
            self.rec.log("world/vehicle", rr.Points3D([vehicle_enu_m]))
            if self._origin is not None:
                self._track.append(grid_m_to_geodetic(vehicle_enu_m[0], vehicle_enu_m[1], self._origin))
                self.rec.log("geo/vehicle", rr.GeoPoints(lat_lon=[self._track[-1]]))
                self.rec.log("geo/track", rr.GeoLineStrings(lat_lon=[self._track]))

    def _log_schedule(self, state: State, node: int) -> None:
        if node:
            link = [self._uav_m(state.cell), self._node_m(node)]
            self.rec.log("world/schedule", rr.LineStrips3D([link], colors=node_color(node)))
            # The slot's link is gone after its slot; the history keeps where each update came from.
            self._updates.append((link, node_color(node)))
            self.rec.log(
                "world/updates",
                rr.LineStrips3D([u[0] for u in self._updates], colors=[u[1] for u in self._updates]),
            )
            quanta = self.model.transmit_quanta_at(state.cell)[node - 1]
            self.rec.log(
                "events",
                rr.TextLog(f"slot {state.slot}: schedule node {node} ({quanta} quanta)", level="INFO"),
            )
        elif self._linked:
            self.rec.log("world/schedule", rr.Clear(recursive=False))
        self._linked = bool(node)

    def _log_nodes_state(self, state: State, slot_s: float | None = None) -> None:
        for k, (aoi, battery) in enumerate(zip(state.aoi, state.battery), start=1):
            self._scalar(f"aoi/node_{k}", aoi)
            self._scalar(f"battery/node_{k}", battery)
            if slot_s is not None:  # a flight's slot clock: the AoI in seconds
                self._scalar(f"aoi_s/node_{k}", aoi * slot_s)

    def log_slot(
        self,
        state: State,
        action: int,
        cost: float,
        sum_aoi: float,
        *,
        mission_time_s: float | None = None,
        vehicle_enu_m: tuple[float, float, float] | None = None,
        vehicle_battery_pct: float | None = None,
        slot_s: float | None = None,
    ) -> None:
        """One slot: `state` = s(n) at the beginning of slot n, `action` taken in it, `cost` = c(n),
        `sum_aoi` = G up to and including slot n. A scheduled update is also logged as an event.
        With a flight's `slot_s`, the AoI in seconds too (`aoi_s/node_<m>`)."""
        self._slot, self._mission_time_s = state.slot, mission_time_s
        self._set_slot_time(state.slot, mission_time_s)
        if self.model.arrived(state) and not self._arrived:
            self.rec.log(
                "events",
                rr.TextLog(f"slot {state.slot}: arrived at the final cell {list(state.cell)}", level="INFO"),
            )
        self._arrived = self.model.arrived(state)
        self._log_position(state.cell, vehicle_enu_m)
        _, node = self.model.decode_action(action)
        self._log_schedule(state, node)
        self._log_nodes_state(state, slot_s)
        self._scalar("uav/slack", self.model.slack(state))
        if vehicle_battery_pct is not None:
            self._style_once("vehicle")
            self._scalar("vehicle/battery_pct", vehicle_battery_pct)
        self._scalar("cost/slot", cost)
        self._scalar("cost/sum_aoi", sum_aoi)

    def log_final(
        self,
        state: State,
        sum_aoi: float,
        *,
        mission_time_s: float | None = None,
        vehicle_enu_m: tuple[float, float, float] | None = None,
        slot_s: float | None = None,
    ) -> None:
        """The state after the last slot (s(tau + 1), the UAV at L_f) and the episode's G."""
        self._slot, self._mission_time_s = state.slot, mission_time_s
        self._set_slot_time(state.slot, mission_time_s)
        self._log_position(state.cell, vehicle_enu_m)
        if self._linked:
            self.rec.log("world/schedule", rr.Clear(recursive=False))
            self._linked = False
        self._log_nodes_state(state, slot_s)
        self._scalar("cost/sum_aoi", sum_aoi)
        self.rec.log(
            "events",
            rr.TextLog(
                f"after slot {state.slot - 1}: at cell {list(state.cell)}, G = {sum_aoi:g}", level="INFO"
            ),
        )

    def log_event(
        self, text: str, *, level: str = "INFO", slot: int | None = None, mission_time_s: float | None = None
    ) -> None:
        """A text event (refused, late slot, MAVLink command and ack, ...). Without `slot` or
        `mission_time_s` it is placed at the last slot logged (slot 0 before the first)."""
        if level not in LEVELS:
            raise ValueError(f"event level {level!r} is not one of {' '.join(LEVELS)}")
        self._set_slot_time(
            self._slot if slot is None else slot,
            self._mission_time_s if mission_time_s is None else mission_time_s,
        )
        self.rec.log("events", rr.TextLog(text, level=level))

    # --- training -------------------------------------------------------------------------------
    def log_train(
        self,
        step: int,
        *,
        loss: float | None = None,
        greedy_sum_aoi: float | None = None,
        epsilon: float | None = None,
        best_known_sum_aoi: float | None = None,
        lower_bound_sum_aoi: float | None = None,
    ) -> None:
        """Training curves at environment step `step`: TD loss, greedy G, exploration epsilon, and
        the G the greedy policy is measured against: the best known (a plan's G, exact or beam
        search) and, where one is given, a lower bound on the optimum."""
        self._style_once("train")
        self.rec.reset_time()
        self.rec.set_time(STEP, sequence=step)
        for entity, value in (
            ("train/loss", loss),
            ("train/greedy_sum_aoi", greedy_sum_aoi),
            ("train/best_known_sum_aoi", best_known_sum_aoi),
            ("train/lower_bound_sum_aoi", lower_bound_sum_aoi),
            ("train/epsilon", epsilon),
        ):
            if value is not None:
                self._scalar(entity, value)

    # --- lifetime -------------------------------------------------------------------------------
    def close(self) -> None:
        """Flush everything and finish the file (its footer written); later calls do nothing."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def record_trace(
    path: str | Path | None,
    model: Model,
    states: list[State],
    actions: list[int],
    costs: list[float],
    *,
    policy: str = "",
    checkpoint: str | None = None,
    spawn: bool = False,
) -> None:
    """Record one episode of the twin: states s(1)..s(k+1), actions and costs c(1)..c(k)."""
    with Recorder(model, path=path, spawn=spawn, policy=policy, checkpoint=checkpoint) as recorder:
        for n, (state, action, cost) in enumerate(zip(states, actions, costs), start=1):
            # G up to slot n as the twin reports it: weighted integer per-node AoI totals.
            recorder.log_slot(state, action, cost, model.sum_aoi_of_states(states[:n]))
        final = states[len(actions)]
        recorder.log_final(final, model.sum_aoi_of_states(states[: len(actions)]))
