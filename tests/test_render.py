"""A recording as the user sees it: rendered by the real rerun viewer, off-screen, and looked at.

The viewer draws into a virtual X display (`xvfb-run`) with Vulkan on the CPU (Mesa's lavapipe; its
GL renderer cannot draw to the R32Float textures rerun needs). Without `xvfb-run` or the `rerun`
binary the test is skipped and says which is missing; `.ci/run` installs both, so CI renders.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from planner.flight.plan import grid_origin
from planner.policies.base import run_episode
from planner.policies.baselines import ExactPolicy
from planner.recording.recorder import TRAJECTORY_COLOR, Recorder
from twin.model import Model
from twin.scenario import load_scenario

WINDOW = "1600x1000"
VIEWER_TIMEOUT_S = 120  # ~7 s on an idle machine, 20-30 s on this loaded 2-core one: generous
# The flight layout's 3D map: the left three fifths, below the top bar, above the events table.
MAP_PANEL = (slice(0.05, 0.70), slice(0.0, 0.58))  # (rows, columns) as fractions of the screenshot
COLOR_TOLERANCE = 40  # per channel: anti-aliasing and blending soften a line's edges
# The trajectory of paper-2 spans ~16 cells; drawn at its radius it covers ~0.6% of the panel, a
# one-pixel hairline ~0.1%.
MIN_TRAJECTORY_FRACTION = 0.002


def _viewer() -> str | None:
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else shutil.which("rerun")


def _flight_recording(path: Path) -> None:
    """A paper-2 flight's recording, the vehicle reporting each cell centre: the twin's values."""
    model = Model(load_scenario("paper-2"))
    _, actions = run_episode(model, ExactPolicy())
    states, costs = model.rollout(actions)
    height_m = model.scenario.height_m
    with Recorder(model, path=path, kind="flight", policy="exact") as recorder:
        recorder.log_map(grid_origin(model.scenario), actions)
        total = 0.0
        for n, (state, action, cost) in enumerate(zip(states, actions, costs), start=1):
            total += cost
            enu = (*recorder.cell_position_m(states[n].cell, height_m)[:2], height_m)
            recorder.log_slot(state, action, cost, total, mission_time_s=12.0 * n, vehicle_enu_m=enu)
        recorder.log_final(states[-1], total, mission_time_s=12.0 * len(actions))


def _screenshot(rrd: Path, png: Path, viewer: str) -> subprocess.CompletedProcess:
    command = ["xvfb-run", "-a", "-s", f"-screen 0 {WINDOW}x24", viewer, str(rrd)]
    command += ["--renderer", "vulkan", "--window-size", WINDOW, "--screenshot-to", str(png)]
    return subprocess.run(command, capture_output=True, text=True, timeout=VIEWER_TIMEOUT_S)


def _panel(image: np.ndarray, panel: tuple[slice, slice]) -> np.ndarray:
    h, w = image.shape[:2]
    rows, cols = panel
    return image[int(rows.start * h) : int(rows.stop * h), int(cols.start * w) : int(cols.stop * w)]


def _fraction_of_color(pixels: np.ndarray, color: tuple[int, int, int]) -> float:
    close = np.abs(pixels.astype(int) - np.array(color)).max(axis=-1) <= COLOR_TOLERANCE
    return float(close.mean())


def test_the_viewer_shows_the_flight_trajectory_on_the_map(tmp_path):
    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run is missing (Debian: apt-get install xvfb xauth mesa-vulkan-drivers)")
    viewer = _viewer()
    if viewer is None:
        pytest.skip("the rerun viewer binary is missing (it comes with rerun-sdk)")
    rrd, png = tmp_path / "flight.rrd", tmp_path / "flight.png"
    _flight_recording(rrd)
    for _ in range(2):  # one retry: a loaded machine can lose the virtual display's first start
        result = _screenshot(rrd, png, viewer)
        if result.returncode == 0 and png.exists():
            break
    assert png.exists(), f"no screenshot (exit {result.returncode}): {result.stderr[-2000:]}"
    image = np.asarray(Image.open(png).convert("RGB"))
    assert image.std() > 5.0, "the screenshot is blank"
    map_panel = _panel(image, MAP_PANEL)
    assert len(np.unique(map_panel.reshape(-1, 3), axis=0)) > 50, "the map panel is blank"
    fraction = _fraction_of_color(map_panel, TRAJECTORY_COLOR)
    assert fraction >= MIN_TRAJECTORY_FRACTION, (
        f"the trajectory colour {TRAJECTORY_COLOR} covers {fraction:.3%} of the map panel, "
        f"less than {MIN_TRAJECTORY_FRACTION:.1%}: drawn too thin to see"
    )
