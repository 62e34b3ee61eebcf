"""A simulator that dies and a new one that comes: the flight computer notices the silence in lockstep,
fails safe with the servo neutral, and flies the new simulator's flight from its clock's 0.

The flight computer runs in process against a sim link on real loopback UDP, fed frame by frame
by the test (``SimWorld`` at point a). The only wall-clock bound asserted is one-sided: the failsafe
does not come before ``PEER_SILENCE_S`` of silence (a loaded machine can only make it later).
"""

from __future__ import annotations

import time

import pytest
from loop_harness import free_udp_port

from autopilot.core.scenario import Scenario
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import ParamTable
from autopilot.vehicle.flight_computer import (
    AUTOPILOT_COMPONENT_ID,
    AUTOPILOT_SYSTEM_ID,
    PEER_SILENCE_S,
    FlightComputer,
)
from autopilot.vehicle.modes import Mode
from autopilot.wire.link import Link
from autopilot.wire.sim_link import (
    SIM_COMPONENT_ID,
    SIM_SYSTEM_ID,
    decode_actuator_frame,
    sensor_frame_messages,
    sim_heartbeat_message,
)
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld

ENGAGE_FRAMES = 2 * 64 + 40
"""Past the scenario's engagement at 2 s (64 Hz frames)."""


class LockstepSim:
    """The test's simulator: one frame at a time, each answered before the next (lockstep)."""

    def __init__(self, port: int, lockstep: bool = True) -> None:
        self.link = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
        self.lockstep = lockstep
        self.new_world()

    def new_world(self) -> None:
        """A new boot: its clock from 0."""
        self.world = SimWorld(get_point("a"), 1, "none", 0, x0=Scenario().initial_state()[None, :])
        self.first = True

    def exchange(self, fc: FlightComputer) -> float:
        msgs = sensor_frame_messages(self.world.sensor_frame())
        if self.first:
            msgs = [sim_heartbeat_message(lockstep=self.lockstep), *msgs]
            self.first = False
        self.link.send_many(msgs)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            fc.poll(0.05)
            frames = [f for f in (decode_actuator_frame(m) for m in self.link.recv_all()) if f is not None]
            if frames:
                self.world.advance(frames[-1].command)
                return float(frames[-1].command.u_rad)
        raise AssertionError("no answer")


@pytest.fixture(params=[True], ids=["lockstep"])
def rig(request):
    port = free_udp_port()
    sim = LockstepSim(port, lockstep=request.param)
    ap = Link(f"udpout:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
    params = ParamTable()
    texts: list[str] = []
    fc = FlightComputer(ap, PitchLoop(params), Scenario(), params, log=texts.append)
    fc.poll(0.0)  # heartbeat: the simulator's udpin learns the autopilot's address
    assert sim.link.wait(2.0) and sim.link.recv_all()
    yield sim, fc, texts
    sim.link.close()
    ap.close()


def _engage_then_fall_silent(sim: LockstepSim, fc: FlightComputer) -> None:
    """Fly past the engagement, then send nothing until the autopilot has failed safe."""
    for _ in range(ENGAGE_FRAMES):
        sim.exchange(fc)
    stopped = time.monotonic()
    while fc.vehicle.mode == Mode.ENGAGED and time.monotonic() - stopped < 30.0:
        fc.poll(0.01)
    assert fc.vehicle.mode == Mode.FAILSAFE


def test_a_silent_lockstep_simulator_means_failsafe_with_the_servo_neutral(rig):
    sim, fc, texts = rig
    u = [sim.exchange(fc) for _ in range(ENGAGE_FRAMES - 1)]
    stopped = time.monotonic()  # before the last frame is sent: the autopilot hears it after this
    u.append(sim.exchange(fc))
    assert fc.decoder.lockstep and fc.vehicle.mode == Mode.ENGAGED and u[-1] != 0.0
    while fc.vehicle.mode == Mode.ENGAGED and time.monotonic() - stopped < 30.0:
        fc.poll(0.01)
    silent_s = time.monotonic() - stopped
    assert fc.vehicle.mode == Mode.FAILSAFE and fc.vehicle.u_rad == 0.0
    assert "simulator silent" in fc.vehicle.failsafe_reason
    assert silent_s >= PEER_SILENCE_S  # never before the bound: a stall of the bridge is no death


def test_a_new_simulator_is_flown_from_its_clock_zero_without_a_restart(rig):
    sim, fc, texts = rig
    _engage_then_fall_silent(sim, fc)
    sim.new_world()
    first = sim.exchange(fc)
    assert fc.vehicle.mode == Mode.STANDBY and first == 0.0  # a new flight, engaged by its scenario
    u = [sim.exchange(fc) for _ in range(ENGAGE_FRAMES)]
    assert fc.vehicle.mode == Mode.ENGAGED
    assert u[: 2 * 64 - 1] == [0.0] * (2 * 64 - 1) and u[-1] != 0.0  # standby until t = 2 s of the new clock
    assert any("new simulator" in t for t in texts)


def test_an_old_simulator_that_resumes_in_sequence_recovers_as_from_any_failsafe(rig):
    sim, fc, texts = rig
    _engage_then_fall_silent(sim, fc)
    recover = int(fc.params["FS_RECOVER_N"])
    u = [sim.exchange(fc) for _ in range(recover - 1)]
    assert u == [0.0] * (recover - 1) and fc.vehicle.mode == Mode.FAILSAFE
    sim.exchange(fc)
    assert fc.vehicle.mode == Mode.ENGAGED
    assert not any("new simulator" in t for t in texts)


@pytest.mark.parametrize("rig", [False], ids=["real time"], indirect=True)
def test_in_real_time_a_new_simulator_is_flown_too(rig):
    """Free-running: the failsafe comes at FS_TIMEOUT_MS without frames, and after the silence the
    new simulator's clock from 0 is a new flight, as in lockstep."""
    sim, fc, texts = rig
    for _ in range(ENGAGE_FRAMES):
        sim.exchange(fc)
    assert fc.vehicle.mode == Mode.ENGAGED and fc.decoder.lockstep is False
    stopped = time.monotonic()
    while not any("simulator silent" in t for t in texts) and time.monotonic() - stopped < 30.0:
        fc.poll(0.01)
    assert fc.vehicle.mode == Mode.FAILSAFE and "no sensor frame" in fc.vehicle.failsafe_reason
    sim.new_world()
    assert sim.exchange(fc) == 0.0 and fc.vehicle.mode == Mode.STANDBY
    u = [sim.exchange(fc) for _ in range(ENGAGE_FRAMES)]
    assert fc.vehicle.mode == Mode.ENGAGED and u[-1] != 0.0


def test_a_strangers_traffic_on_the_sim_link_does_not_keep_a_dead_simulator_alive(rig):
    sim, fc, texts = rig
    for _ in range(ENGAGE_FRAMES):
        sim.exchange(fc)
    stranger = Link(f"udpout:127.0.0.1:{fc.sim.conn.port.getsockname()[1]}", 77, 1)
    try:
        stopped = time.monotonic()
        while fc.vehicle.mode == Mode.ENGAGED and time.monotonic() - stopped < 30.0:
            stranger.send(stranger.mav.heartbeat_encode(6, 8, 0, 0, 0))  # to the autopilot: not the simulator's ids
            fc.poll(0.01)
    finally:
        stranger.close()
    assert fc.vehicle.mode == Mode.FAILSAFE and "simulator silent" in fc.vehicle.failsafe_reason
