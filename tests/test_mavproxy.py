"""MAVProxy (from PyPI), a second independent ground station, on `planner sitl` after the planner flew.

MAVProxy runs as a user would run it, in its own process, driven through its command line on
stdin: it connects, downloads every parameter with PARAM_REQUEST_LIST (its `param_ftp` setting off:
the embedded vehicle serves no MAVLink FTP, and MAVProxy's FTP attempt would only wait 12 s for its
own timeout; tests/test_vehicle_params.py checks an FTP request is ignored), reads the planner's
mission back and the fence, and never reports a fence breach. Every wait is bounded.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_fly import fly, start_sitl, stop

from mission.wpl import read_wpl
from twin.vehicle.params import PARAMS

pytest.importorskip("MAVProxy")
pytestmark = pytest.mark.slow  # a flight between processes, then MAVProxy
MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
WAIT_S = 60.0  # the bound on every wait: MAVProxy starts slowly on a loaded machine


class MavProxy:
    """mavproxy.py on `master`, its console on a pipe: `send` a command, `expect` a line."""

    def __init__(self, master: str, state_dir: Path):
        self.proc = subprocess.Popen(
            [sys.executable, MAVPROXY, "--master", master, "--nowait", "--state-basedir", str(state_dir)]
            + ["--cmd", "set param_ftp 0"],  # before its main loop starts: no FTP try, no 12 s wait
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = WAIT_S) -> re.Match:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                match = re.search(pattern, line)
                if match:
                    return match
            time.sleep(0.1)
        raise AssertionError(
            f"MAVProxy never printed {pattern!r}; its output:\n" + "\n".join(self.lines[-40:])
        )

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)


def test_mavproxy_downloads_every_parameter_reads_the_mission_back_and_sees_no_fence_breach(tmp_path):
    proc, url = start_sitl("tcp:127.0.0.1:0", speedup="100")
    mavproxy = None
    try:
        flown = fly("--connect", url, "--mode", "mission")
        assert flown.returncode == 0, flown.stderr
        planned = tmp_path / "planned.waypoints"
        plan = subprocess.run(
            [
                sys.executable,
                "-m",
                "planner.cli",
                "plan",
                "paper-2",
                "--policy",
                "exact",
                "--out",
                str(planned),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert plan.returncode == 0, plan.stderr
        mavproxy = MavProxy(url, tmp_path / "mavproxy")
        mavproxy.expect(r"Detected vehicle 1:1")
        assert int(mavproxy.expect(r"Received (\d+) parameters").group(1)) == len(PARAMS)
        mavproxy.send("param show WPNAV_SPEED")
        mavproxy.expect(r"WPNAV_SPEED\s+1000")
        mavproxy.send("wp list")
        count = int(mavproxy.expect(r"Saved (\d+) waypoints").group(1))
        mavproxy.send("fence list")
        mavproxy.expect(r"Requesting 4 fence items")
        time.sleep(2.0)  # a few more SYS_STATUS for MAVProxy's fence module to judge
        output = "\n".join(mavproxy.lines)
    finally:
        if mavproxy is not None:
            mavproxy.close()
        stop(proc)
    assert "fence breach" not in output
    downloaded = read_wpl(tmp_path / "mavproxy" / "way.txt")
    expected = read_wpl(planned)
    assert count == len(expected) == len(downloaded)
    # ArduPilot stores positions in MAV_FRAME_GLOBAL_RELATIVE_ALT, not its _INT twin that was
    # uploaded, and returns an item without a position in frame 0
    plain = {
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_MISSION: 0,
    }
    for got, want in zip(downloaded[1:], expected[1:]):  # seq 0 is the vehicle's home, as it reports it
        assert (got.command, got.frame) == (want.command, plain.get(want.frame, want.frame))
        assert (got.param1, got.param2) == (want.param1, want.param2)  # the schedule: node, slot
        assert abs(got.x - want.x) <= 5 and abs(got.y - want.y) <= 5  # way.txt keeps 6 decimals
        assert got.z == pytest.approx(want.z, abs=0.01)
