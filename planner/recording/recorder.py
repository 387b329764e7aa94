"""Rerun recordings of flights, evaluations and training runs (README, "Recordings").

A `Recorder` is a thin layer that the flight, evaluation and training loops call, never the other
way round: one `log_*` method per kind of thing shown, styling logged once as static data, and the
default blueprint built in one place (`blueprint`). Each recorder owns its own
`rr.RecordingStream`, so several recordings can coexist in one process.

Positions are metres in the local ENU frame: cell (i, j) has its centre at (c*i, c*j), the UAV
flies at z = h and the nodes sit at z = 0 (docs/model.md, Geometry).

Entity paths (stable):

| path | what | when |
| --- | --- | --- |
| `world/grid` | cell boundaries, `LineStrips3D` | static |
| `world/nodes` | ground nodes, labelled `Points3D` | static |
| `world/start`, `world/final` | L_i and L_f, `Boxes3D` | static |
| `scenario`, `policy` | the scenario YAML, the policy and checkpoint, `TextDocument` | static |
| `world/uav` | the twin's cell centre at height h, `Points3D` | per slot |
| `world/vehicle` | the vehicle's reported ENU position, `Points3D` | per slot, flights |
| `world/trajectory` | the UAV's cells so far, `LineStrips3D` | per slot |
| `world/schedule` | link UAV to the node scheduled in the slot, `LineStrips3D` | per slot |
| `aoi/node_<m>`, `battery/node_<m>` | A_m(n) and e_m(n) in quanta, `Scalars` | per slot |
| `uav/slack` | t_u(n), slots to spare, `Scalars` | per slot |
| `vehicle/battery_pct` | the vehicle's reported battery, `Scalars` | per slot, flights |
| `cost/slot`, `cost/sum_aoi` | c(n) and G up to slot n, `Scalars` | per slot |
| `events` | schedules, refusals, late slots, MAVLink commands and acks, `TextLog` | any time |
| `train/loss`, `train/greedy_sum_aoi`, `train/epsilon` | training curves, `Scalars` | per step |
| `train/best_known_sum_aoi`, `train/lower_bound` | best known G, certified bound, `Scalars` | per step |

Timelines: `slot` (sequence, n), `mission_time` (duration, seconds since take-off, when known),
`step` (sequence, training steps).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb
import yaml

from twin.model import Model, State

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
UAV_COLOR = (20, 20, 20)
VEHICLE_COLOR = (255, 0, 255)
GRID_COLOR = (160, 160, 160)
START_COLOR = (44, 160, 44)
FINAL_COLOR = (214, 39, 40)


class RecorderError(RuntimeError):
    """A recording that cannot be made: the message says why and what to do instead."""


def node_color(node: int) -> tuple[int, int, int]:
    """The colour of node m (1-based) on the map and in the AoI and battery plots."""
    return NODE_COLORS[(node - 1) % len(NODE_COLORS)]


def blueprint() -> rrb.Blueprint:
    """The default layout: map and events on the left, AoI and battery on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="map"),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="aoi", name="AoI"),
                rrb.TimeSeriesView(origin="battery", name="battery (quanta)"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="cost", name="cost"),
                    rrb.TimeSeriesView(origin="uav", name="slack"),
                    rrb.TimeSeriesView(origin="vehicle", name="vehicle"),
                    rrb.TimeSeriesView(origin="train", name="training"),
                    rrb.TextDocumentView(contents=["/scenario", "/policy"], name="scenario"),
                ),
            ),
            column_shares=[3, 2],
        ),
    )


def _viewer_executable() -> str | None:
    """The `rerun` viewer installed beside this interpreter, if any (else PATH decides)."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else None


class Recorder:
    """Writes one rerun recording of a mission (or a training run) of `model`'s scenario.

    `path`: the `.rrd` file to write; `spawn`: also stream to a newly spawned viewer. At least one
    of the two is required. `policy` and `checkpoint` are recorded as a static text document.
    """

    def __init__(
        self,
        model: Model,
        *,
        path: str | Path | None = None,
        spawn: bool = False,
        policy: str = "",
        checkpoint: str | None = None,
        application_id: str = "uav-aoi-planner",
    ):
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
        self.rec.set_sinks(*sinks, default_blueprint=blueprint())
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
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # ENU: x east, y north
        self._log_grid()
        self._log_nodes()
        self._log_cells()
        self._log_documents(policy, checkpoint)
        self._log_styles()

    def _log_grid(self) -> None:
        g, c = self.model.grid_size, self._cell_m
        lo, hi = -c / 2, c * (g - 0.5)  # cell boundaries lie half a cell off the centres
        edges = [c * (k - 0.5) for k in range(g + 1)]
        strips = [[(x, lo, 0.0), (x, hi, 0.0)] for x in edges] + [[(lo, y, 0.0), (hi, y, 0.0)] for y in edges]
        self.rec.log("world/grid", rr.LineStrips3D(strips, colors=GRID_COLOR, radii=0.5), static=True)

    def _log_nodes(self) -> None:
        m = self.model.num_nodes
        self.rec.log(
            "world/nodes",
            rr.Points3D(
                [self._node_m(k) for k in range(1, m + 1)],
                colors=[node_color(k) for k in range(1, m + 1)],
                labels=[f"node {k}" for k in range(1, m + 1)],
                radii=self._cell_m / 8,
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
            rr.Points3D.from_fields(colors=UAV_COLOR, radii=c / 10, labels="UAV", show_labels=True),
            static=True,
        )
        self.rec.log(
            "world/trajectory", rr.LineStrips3D.from_fields(colors=UAV_COLOR, radii=1.5), static=True
        )
        self.rec.log("world/schedule", rr.LineStrips3D.from_fields(radii=2.0), static=True)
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
                    colors=VEHICLE_COLOR, radii=self._cell_m / 12, labels="vehicle", show_labels=True
                ),
                static=True,
            )
            self._log_series_names((("vehicle/battery_pct", "battery %"),))
        else:
            self._log_series_names(
                (
                    ("train/loss", "loss"),
                    ("train/greedy_sum_aoi", "greedy G"),
                    ("train/epsilon", "epsilon"),
                    ("train/best_known_sum_aoi", "best known plan"),
                    ("train/lower_bound", "certified lower bound"),
                )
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

    def _log_schedule(self, state: State, node: int) -> None:
        if node:
            self.rec.log(
                "world/schedule",
                rr.LineStrips3D([[self._uav_m(state.cell), self._node_m(node)]], colors=node_color(node)),
            )
            quanta = self.model.transmit_quanta_at(state.cell)[node - 1]
            self.rec.log(
                "events",
                rr.TextLog(f"slot {state.slot}: schedule node {node} ({quanta} quanta)", level="INFO"),
            )
        elif self._linked:
            self.rec.log("world/schedule", rr.Clear(recursive=False))
        self._linked = bool(node)

    def _log_nodes_state(self, state: State) -> None:
        for k, (aoi, battery) in enumerate(zip(state.aoi, state.battery), start=1):
            self._scalar(f"aoi/node_{k}", aoi)
            self._scalar(f"battery/node_{k}", battery)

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
    ) -> None:
        """One slot: `state` = s(n) at the beginning of slot n, `action` taken in it, `cost` = c(n),
        `sum_aoi` = G up to and including slot n. A scheduled update is also logged as an event."""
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
        self._log_nodes_state(state)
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
    ) -> None:
        """The state after the last slot (s(tau + 1), the UAV at L_f) and the episode's G."""
        self._slot, self._mission_time_s = state.slot, mission_time_s
        self._set_slot_time(state.slot, mission_time_s)
        self._log_position(state.cell, vehicle_enu_m)
        if self._linked:
            self.rec.log("world/schedule", rr.Clear(recursive=False))
            self._linked = False
        self._log_nodes_state(state)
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
        lower_bound: float | None = None,
    ) -> None:
        """Training curves at environment step `step`: TD loss, greedy G, exploration epsilon, and
        the best known plan's G and the certified lower bound the greedy G is measured against."""
        self._style_once("train")
        self.rec.reset_time()
        self.rec.set_time(STEP, sequence=step)
        for entity, value in (
            ("train/loss", loss),
            ("train/greedy_sum_aoi", greedy_sum_aoi),
            ("train/epsilon", epsilon),
            ("train/best_known_sum_aoi", best_known_sum_aoi),
            ("train/lower_bound", lower_bound),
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
