"""Shared fixtures: real recordings made by the demo (no hand-made stand-ins)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from loop_harness import free_udp_port  # noqa: E402


@pytest.fixture(scope="session")
def demo_recording(tmp_path_factory) -> Path:
    """One two-process demo flight (point a, seed 0, lockstep paced at 4x real time so the
    records are spaced as a flight's are, with a ground-station link), recorded once per
    test session. The folder holds sim.tlog (the bridge's link),
    autopilot-sim.tlog and autopilot-gcs0.tlog (the autopilot's links), true_state.csv and
    summary.json."""
    from sim_bridge.envelope import get_point
    from tools.demo import run_demo
    from tools.flight_setup import FlightSetup

    # The tests count the records of a flight whose every frame was answered within the
    # lockstep's 20 ms resend interval. A stall of the shared machine longer than that makes
    # the bridge send a frame again (correct, and the same flight), with one record more of
    # each: such a recording is made again, at most twice.
    for _ in range(3):
        out = tmp_path_factory.mktemp("demo")
        run_demo(out, FlightSetup(get_point("a")), speed=4.0, gcs=[f"udpout:127.0.0.1:{free_udp_port()}"])
        if " 0 resends" in (out / "sim.log").read_text():
            break
    return out


@pytest.fixture(scope="session")
def standby_flight(tmp_path_factory) -> Path:
    """A 30 s demo flight (point a, seed 0, lockstep at 4x real time) that a scripted ground station
    puts in STANDBY at t = 15 s and ENGAGED again at t = 20 s, as `mode STANDBY` and `mode ENGAGED`
    in MAVProxy would: the acceptance flight of the mode switch, shortened from 300 s (the second
    engagement keeps the whole metric window, [3, 8] s of the segment)."""
    from autopilot.core.scenario import Scenario
    from autopilot.vehicle.modes import Mode
    from sim_bridge.envelope import get_point
    from tools.demo import run_demo
    from tools.flight_setup import FlightSetup
    from tools.mode_script import ModeStep

    out = tmp_path_factory.mktemp("standby")
    run_demo(out, FlightSetup(get_point("a"), scenario=Scenario(duration_s=30.0)), speed=4.0,
             mode_steps=[ModeStep(15.0, Mode.STANDBY), ModeStep(20.0, Mode.ENGAGED)])
    return out
