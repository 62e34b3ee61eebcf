"""The flight computer (``FlightComputer``) and ``open_flight_computer``, which builds the one that
``pitchloop autopilot`` runs: it answers every sensor frame with an actuator frame, runs the modes
(standby / engaged / failsafe, with the failsafe rules) and serves the ground-station links.
Details: docs/sim_link.md, section "Module notes: autopilot/vehicle/flight_computer.py".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

from autopilot.core.scenario import Scenario
from autopilot.core.timing import FRAME_PERIOD_S
from autopilot.gcs.signing import unsigned_control_warning
from autopilot.gcs.station import GroundStation
from autopilot.gcs.telemetry import vehicle_heartbeat
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.loop.scheduler import PAPER_SCHEDULE, clamped_notably, load_schedule
from autopilot.loop.watchdog import LossOfControlWatchdog
from autopilot.params import ParamTable, schedule_specs
from autopilot.vehicle.modes import Mode
from autopilot.vehicle.param_file import ParamStore, flight_params, shipped_set
from autopilot.vehicle.state import SetAttitudeTarget, SetMode, VehicleState
from autopilot.wire.frames import ActuatorCommand
from autopilot.wire.link import (
    AUTOPILOT_COMPONENT_ID,
    AUTOPILOT_SYSTEM_ID,
    LOCKSTEP_SPIN_S,
    MAVLINK,
    Link,
    load_signing_key,
    wait_readable,
)
from autopilot.wire.sim_link import (
    SIM_COMPONENT_ID,
    SIM_SERVO_RAW_RATE_HZ,
    SIM_SYSTEM_ID,
    Duplicate,
    Rejected,
    SensorFrameDecoder,
    SensorTimeRate,
    SimulationEnded,
    actuator_frame_messages,
)
from autopilot.wire.statustext import StatusTexts
from autopilot.wire.tlog import TlogWriter

PEER_SILENCE_S = 0.5
"""Nothing at all from the simulator's ids for this long of wall time: it is gone. A live lockstep bridge
resends the frame it waits on every 20-50 ms (``sim_bridge.bridge.RESEND_S``, ``RESEND_MAX_S``), a real-time
one sends 64 frames a second, so 0.5 s is 10 to 25 resends missed. In lockstep this is the failsafe's only wall-clock
bound (a stall of the autopilot costs the world nothing, but a dead simulator must not leave the
servo at its last command); in either mode the next frame, whatever its clock, starts a new flight."""
POLL_GAP_S = 0.05
"""The most one gap between two polls adds to the silence: polls come every 5 ms or less, so a longer gap
is the autopilot's own stall, not the simulator's silence."""
STALE_REPORTS = 2
"""Servo reports in a row older than FS_TIMEOUT_MS that mean the autopilot-to-simulator direction is lost."""
def _quiet(text: str) -> None:
    """The default ``log``: events go nowhere unless the caller says where (``pitchloop autopilot``: stderr)."""


SEVERITY = {"emergency": 0, "alert": 1, "critical": 2, "error": 3, "warning": 4, "notice": 5, "info": 6}


class FlightComputer:
    """Modes, failsafe and the per-frame pitch loop between a sim link and ground stations."""

    def __init__(self, sim: Link, loop: PitchLoop, scenario: Scenario, params: ParamTable,
                 gcs: list[GroundStation] | None = None, vehicle: VehicleState | None = None,
                 engage_by_scenario: bool = True, sim_system_id: int = SIM_SYSTEM_ID,
                 sim_component_id: int = SIM_COMPONENT_ID, log=None, param_store: ParamStore | None = None) -> None:
        """``param_store``: where accepted parameter changes are saved (``--params FILE``)."""
        self.sim, self.loop, self.scenario, self.params = sim, loop, scenario, params
        self.param_store = param_store
        self.gcs = gcs or []
        self.vehicle = vehicle or VehicleState(controller=loop.controller_name)
        self.vehicle.rate_sensors = loop.rate_sensors
        self.decoder = SensorFrameDecoder(sim_system_id, sim_component_id, rate_required=loop.rate_sensors)
        self.engage_by_scenario = engage_by_scenario
        self.log = log if log is not None else _quiet
        self._auto_engage_pending = engage_by_scenario
        self._last_frame_wall: float | None = None
        self._last_check_s: float | None = None
        self._silent_s = 0.0
        self._rx_seen = 0
        self._peer_lost = False
        self._ended = False
        """The simulator said its flight is over: its silence after that is no failure."""
        self._answered_wall: float | None = None
        self._spin_s = 0.0
        self._good_frames = 0
        self._last_good_ms: int | None = None
        self._answer: tuple[int, list] | None = None
        """(time_boot_ms, messages) of the last answer, sent again for a resend of that frame."""
        self._held = ActuatorCommand(0.0, 0.0)
        self._stale_reports = 0
        self._target: tuple[float, float] | None = None
        self._next_sim_heartbeat = 0.0
        self._sim_heartbeat_mode: Mode | None = None
        self._clamped = False
        self._fds: list[int] | None = None
        self._servo_raw_rate = SensorTimeRate(SIM_SERVO_RAW_RATE_HZ)
        self._texts = StatusTexts()
        self.watchdog = LossOfControlWatchdog(params)
        for link in (sim, *(g.link for g in self.gcs)):
            link.on_device_event = self.say
            link.on_fd_change = self._forget_fds

    # --- events ---------------------------------------------------------------
    def say(self, severity: str, text: str) -> None:
        """An event for everyone who keeps a record: stderr, the sim link (its tlog) and ground stations."""
        self.log(text)
        self.sim.send_many(self._texts.messages(SEVERITY[severity], text))
        for g in self.gcs:
            g.statustext(SEVERITY[severity], text)

    def _frame_waiting(self) -> bool:
        """The sim link has input (a sensor frame, likely): ground-station work stops for it."""
        return self.sim.wait(0.0)

    def _forget_fds(self) -> None:
        """A link's descriptor changed (a device lost or open again, a TCP client come or gone): the poll
        set is made anew at the next poll, never select()ed with a closed descriptor."""
        self._fds = None

    def set_mode(self, mode: Mode, why: str) -> None:
        if mode == self.vehicle.mode:
            return
        bad = mode in (Mode.FAILSAFE, Mode.LOST_CONTROL)
        self.vehicle.mode = mode
        self.vehicle.failsafe_reason = why if bad else ""
        self.vehicle.count(f"mode_{mode.name.lower()}")
        self._good_frames = 0
        self.say("critical" if bad else "info", f"mode {mode.name}: {why}")

    def fail(self, why: str) -> None:
        """Sensors or the actuator link failed: FAILSAFE if engaged; a recovery starts counting anew."""
        self._good_frames = 0
        self.vehicle.sensors_healthy = False
        if self.vehicle.mode == Mode.ENGAGED:
            self.set_mode(Mode.FAILSAFE, why)
            self.vehicle.u_rad = 0.0

    def apply(self, request) -> None:
        if isinstance(request, SetMode):
            why = request.refused or self.vehicle.mode_refusal(request.mode)
            if why:
                self.vehicle.count("mode_refused")
                self.say("warning", f"{request.mode.name} refused: {why}")
            else:
                self.vehicle.intended_mode = request.mode
                if request.mode == Mode.ENGAGED:
                    self._engage("ground station command")
                else:
                    self.set_mode(request.mode, "ground station command")
        elif isinstance(request, SetAttitudeTarget):
            rate = request.dtheta_c_rad_s if request.dtheta_c_rad_s is not None else 0.0
            self._target = (request.theta_c_rad, rate)
            self.vehicle.count("attitude_targets")

    def _engage(self, why: str) -> None:
        """Every way into ENGAGED. Already engaged: nothing changes (the watchdog keeps counting).
        Callers have checked ``VehicleState.mode_refusal`` (a ground station's request) or made their own
        rule (the scenario, FAILSAFE's recovery); a tripped watchdog is reset only once it
        has cleared. Whether the watchdog starts afresh (a new allowance) is its own rule: only after
        the loop has been off for the clearing time (``LossOfControlWatchdog._disengaged``)."""
        if self.vehicle.mode == Mode.ENGAGED or self.vehicle.engage_refusal:
            return
        if self.watchdog.tripped:
            self.watchdog.reset()
        self._auto_engage_pending = False
        self.set_mode(Mode.ENGAGED, why)

    def _sensor_gap(self, time_boot_ms: int) -> None:
        """Sensor-clock outage: no good frame for longer than the timeout before this one."""
        last = self._last_good_ms
        if last is not None and time_boot_ms - last > self.params["FS_TIMEOUT_MS"]:
            self.fail(f"no good sensor frame for {time_boot_ms - last} ms (sensor time)")

    def _actuator_link(self, time_boot_ms: int) -> bool:
        """False once STALE_REPORTS servo reports in a row say the servo applies a command older than
        the timeout (two, so that one stray report cannot trip the failsafe); the last verdict between reports."""
        report = self.decoder.servo_report
        if report is None or report.frame_time_boot_ms != time_boot_ms:
            return self._stale_reports < STALE_REPORTS
        age_ms = time_boot_ms - report.applied_time_boot_ms
        if age_ms <= self.params["FS_TIMEOUT_MS"]:
            self._stale_reports = 0
            return True
        self._stale_reports += 1
        if self._stale_reports < STALE_REPORTS:
            return True
        if self.vehicle.mode != Mode.STANDBY:
            self.fail(f"actuator link lost: the servo applies a command {age_ms} ms old")
        return False

    def on_event(self, event, now_s: float) -> None:
        """What the decoder made of a message: a frame, a resend, a refused frame, or nothing."""
        if event is None:
            return
        if type(event) is Duplicate:
            answer = self._answer
            if answer is not None and answer[0] == event.time_boot_ms:
                self.sim.send_many(answer[1])
                self.vehicle.count("resends_answered")
            return
        if type(event) is Rejected:
            self.on_rejected(event, now_s)
            return
        if type(event) is SimulationEnded:
            self.on_simulation_ended()
            return
        self.on_frame(event, now_s)

    def on_simulation_ended(self) -> None:
        """The simulator's last frame has gone: the flight is over, so stand by (servo neutral,
        not armed, system_status STANDBY) rather than fail safe on the silence that follows."""
        self._auto_engage_pending = False
        self._ended = True
        self.decoder.expect_new_peer()  # the next frame is a new flight, whatever its clock
        self.set_mode(Mode.STANDBY, "simulation ended")
        self.vehicle.u_rad = 0.0

    def on_rejected(self, event: Rejected, now_s: float) -> None:
        """A frame in sequence with a bad field: not flown; answered with the held command, or
        neutral once the sensors have been bad for longer than the timeout."""
        self._last_frame_wall = now_s
        self._good_frames = 0
        self._sensor_gap(event.time_boot_ms)
        if self.vehicle.mode != Mode.ENGAGED:  # a pitch not known is not one within bounds: no clearing
            self.watchdog.step(event.time_boot_ms / 1000.0, math.nan, math.nan, False)
            self.vehicle.engage_refusal = self.watchdog.cleared()
        command = self._held if self.vehicle.mode == Mode.ENGAGED else ActuatorCommand(0.0, 0.0)
        self._answer_frame(event.time_boot_ms, command, self.vehicle.mode == Mode.ENGAGED)

    def on_frame(self, frame, now_s: float) -> None:
        """One valid sensor frame: modes, pitch loop, actuator frame."""
        self._last_frame_wall = now_s
        # The next frame came within the polling window of the last answer (an unpaced lockstep
        # bridge): poll before sleeping while waiting for the one after. Paced or real time: sleep.
        answered = self._answered_wall
        self._spin_s = LOCKSTEP_SPIN_S if answered is not None and now_s - answered < LOCKSTEP_SPIN_S else 0.0
        t_ms = frame.time_boot_ms
        self._peer_lost = self._ended = False
        if self.decoder.restarted:
            self._new_flight()
        self._sensor_gap(t_ms)
        self._last_good_ms = t_ms
        link_ok = self._actuator_link(t_ms)
        self.vehicle.sensors_healthy = True
        v = self.vehicle
        if self._auto_engage_pending and v.mode == Mode.STANDBY and self.scenario.engaged(frame.time_s):
            self._auto_engage_pending = False
            if not v.mode_refusal(Mode.ENGAGED):
                self._engage(f"scenario engagement at t = {frame.time_s:.3f} s")
        if v.mode == Mode.FAILSAFE and link_ok:
            self._good_frames += 1
            # A loss of control is left only by a ground station's request, never by a recovery.
            if self._good_frames >= self.params["FS_RECOVER_N"] and not self.watchdog.tripped:
                self._engage(f"sensors and actuator link good for {self._good_frames} frames")
        engaged = v.mode == Mode.ENGAGED
        command = self.loop.step(frame, engaged, self._target if engaged else None)
        status = self.loop.status
        v.loop = status
        watch = self.watchdog.step(frame.time_s, status.theta_rad, status.theta_c_rad, engaged)
        if watch.tripped and engaged:
            self.set_mode(Mode.LOST_CONTROL, watch.reason)
            engaged = False
            command = ActuatorCommand(0.0, 0.0)  # neutral from this very frame
        v.engage_refusal = self.watchdog.cleared()
        v.u_rad = float(command.u_rad)
        clamped = clamped_notably(status.gains)
        if clamped and not self._clamped:
            self.say("warning", f"air data outside envelope: p {status.air.p_psf:.0f} psf, "
                                f"M {status.air.mach:.2f}; gains clamped")
            v.count("clamping_events")
        self._clamped = clamped
        self._held = ActuatorCommand(float(command.at(FRAME_PERIOD_S)), 0.0)
        self._answer_frame(t_ms, command, engaged, float(status.theta_c_rad), float(status.dtheta_c_rad_s))

    def _answer_frame(self, time_boot_ms: int, command: ActuatorCommand, engaged: bool,
                      theta_c_rad: float = 0.0, dtheta_c_rad_s: float = 0.0) -> None:
        flags = MAVLINK.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAVLINK.MAV_MODE_FLAG_HIL_ENABLED
        if engaged:
            flags |= MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED
        msgs = actuator_frame_messages(time_boot_ms, command, flags, theta_c_rad, dtheta_c_rad_s,
                                       servo_raw=self._servo_raw_rate.due(time_boot_ms),
                                       lockstep=self.decoder.lockstep is True)
        self.sim.send_many(msgs)
        self._answer = (time_boot_ms, msgs)
        self._answered_wall = time.monotonic()

    def _new_flight(self) -> None:
        """A new simulator after silence (its clock not in sequence with the old one): start over as
        at a first start, except that a loss of control stays until a ground station clears it."""
        self.decoder.restarted = False
        self.loop.reset()
        self._answer = None
        self._last_good_ms = None
        self._stale_reports = 0
        self._held = ActuatorCommand(0.0, 0.0)
        if not self.watchdog.tripped:
            self.watchdog.reset()
            self._auto_engage_pending = self.engage_by_scenario
            if self.vehicle.mode != Mode.STANDBY:
                self.set_mode(Mode.STANDBY, "a new simulator (its clock restarted)")
        self.say("info", "new simulator: a new flight")

    def _peer_silence(self, now_s: float) -> None:
        """Wall-clock silence of the simulator (any message from its ids counts; a stranger's traffic on
        the link does not keep it alive) while the autopilot listens: the simulator is gone. A stall of
        the autopilot itself (the machine paused, the process stopped) counts at most POLL_GAP_S: what the
        simulator sent meanwhile is read before this is judged, and a simulator stalled with it is not dead."""
        seen = self.decoder.stats.from_sim
        last, self._last_check_s = self._last_check_s, now_s
        if seen != self._rx_seen:
            self._rx_seen, self._silent_s = seen, 0.0
            return
        if last is None or self._rx_seen == 0 or self._peer_lost:
            return
        self._silent_s += min(max(now_s - last, 0.0), POLL_GAP_S)
        if self._silent_s <= PEER_SILENCE_S:
            return
        self._peer_lost = True
        self.decoder.expect_new_peer()
        self._held = ActuatorCommand(0.0, 0.0)
        self.vehicle.u_rad = 0.0
        if self._ended:
            return
        why = f"simulator silent for {1000 * self._silent_s:.0f} ms: link lost"
        if self.vehicle.mode == Mode.ENGAGED:
            self.fail(why)
        else:
            self.vehicle.sensors_healthy = False
            self.say("warning", why)

    def check_failsafe(self, now_s: float) -> None:
        """Wall-clock outage: the simulator silent (either mode), or, against a free-running
        simulator, no sensor frame for FS_TIMEOUT_MS (in lockstep the world waits)."""
        self._peer_silence(now_s)
        last = self._last_frame_wall
        if last is None or self.decoder.lockstep:
            return
        if now_s - last > self.params["FS_TIMEOUT_MS"] / 1000.0:
            if self.vehicle.sensors_healthy or self.vehicle.mode == Mode.ENGAGED:
                self.fail(f"no sensor frame for {1000 * (now_s - last):.0f} ms")
            self._good_frames = 0

    # --- loop ------------------------------------------------------------------
    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input on any link, then handle everything pending."""
        if self._fds is None:
            self._fds = [fd for fd in (link.fileno() for link in [self.sim, *(g.link for g in self.gcs)])
                         if fd is not None]
        gcs = self.gcs
        if gcs and any(g.queued for g in gcs):
            timeout_s = 0.0
        if not gcs:
            readable = self.sim.wait(timeout_s, self._spin_s)
        else:
            readable = wait_readable(self._fds, timeout_s, self._spin_s)  # none open: it sleeps
        if not readable:
            self._spin_s = 0.0  # nothing came in time: sleep while waiting until frames come back promptly
        now = time.monotonic()
        feed, on_event = self.decoder.feed, self.on_event
        frames = self.decoder.stats.frames
        for msgs in self.sim.recv_reads():  # answers each frame before reading on
            for msg in msgs:
                event = feed(msg)
                if event is not None:
                    on_event(event, time.monotonic())
            if self.decoder.stats.frames != frames:
                break  # a new frame answered: what follows is the next poll's (one frame a poll)
        for g in gcs:  # a bounded share of each station's traffic (autopilot.gcs.limits), a new frame first
            for request in g.handle(now, frame_waiting=self._frame_waiting):
                self.apply(request)
        if self.param_store is not None:
            self.param_store.sync(now)  # an accepted PARAM_SET goes to the writer thread at once
        now = time.monotonic()
        self.check_failsafe(now)
        d = self.decoder.stats
        self.vehicle.counters.update(sensor_frames=d.frames, sensor_rejected=d.rejected,
                                     sensor_foreign=d.foreign, sensor_duplicates=d.duplicates,
                                     sensor_out_of_sequence=d.out_of_sequence,
                                     sim_bad_packets=self.sim.counters.rx_bad)
        for g in gcs:
            g.publish(now)
            g.link.flush_log()
        self.sim.flush_log()
        if now >= self._next_sim_heartbeat or self.vehicle.mode != self._sim_heartbeat_mode:
            # Lets a udpin bridge learn our address; also what a HIL simulator expects. A mode change
            # goes out at once, so the sim-link log says when the loop engaged (replay refly reads it).
            self._sim_heartbeat_mode = self.vehicle.mode
            self.sim.send(vehicle_heartbeat(self.vehicle))
            self._next_sim_heartbeat = now + 1.0

    def run(self, should_stop: Callable[[], bool], idle_exit_s: float | None = None) -> None:
        while not should_stop():
            self.poll(0.005)
            if (idle_exit_s is not None and self._last_frame_wall is not None
                    and time.monotonic() - self._last_frame_wall > idle_exit_s):
                return


def open_flight_computer(sim_url: str, gcs_urls: list[str] | None = None, *,
                         rates: list[tuple[str, float]] | None = None, gcs_key: str | None = None,
                         gcs_sysids: list[int] | None = None, controller: str = "hybrid", rate_sensors: bool = True,
                         schedule: str = PAPER_SCHEDULE.name, profile: str = "paper", engage: str = "scenario",
                         params: str | None = None, param_overrides: list[str] | None = None,
                         allow_unvalidated: bool = False, tlog_dir: str | None = None,
                         sim_sysid: int = SIM_SYSTEM_ID, log: Callable[[str], None] = _quiet) -> FlightComputer:
    """The flight computer of ``pitchloop autopilot``, from plain values: the schedule and the parameter
    table read and checked (``params``: a store FILE or a shipped set's name, under ``param_overrides``),
    the sim link and one ground station per URL opened (tlogs in ``tlog_dir``), the store attached.
    Its events, and the warnings of opening it, go to ``log``; ValueError for a value that does not fit."""
    gains = load_schedule(schedule)
    specs = schedule_specs(schedule)
    shipped = shipped_set(params, schedule) if params else None
    if params and not shipped and not Path(params).resolve().parent.is_dir():
        raise ValueError(f"--params {params}: no directory {Path(params).resolve().parent} to keep it in")
    table, stored = flight_params(params, param_overrides, specs, str(schedule),
                                  check_region=not allow_unvalidated, must_exist=False)
    scenario = Scenario(profile=profile)
    folder = Path(tlog_dir) if tlog_dir else None

    def tlog(name: str) -> TlogWriter | None:
        return TlogWriter(folder / f"{name}.tlog") if folder else None

    sim = Link(sim_url, AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, tlog("autopilot-sim"), "sim")
    vehicle = VehicleState(controller=controller)
    key = load_signing_key(gcs_key) if gcs_key else None
    stations = []
    for i, url in enumerate(gcs_urls or []):
        link = Link(url, AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, tlog(f"autopilot-gcs{i}"), f"gcs{i}")
        warning = unsigned_control_warning(url, key is not None)
        if warning:
            log(f"WARNING: {warning}")
        station = GroundStation(link, table, vehicle, rates_hz=dict(rates or ()), require_signed=key is not None,
                                gcs_sysids=gcs_sysids, connect_warning=warning)
        if key is not None:
            link.setup_signing(key, allow_unsigned=station.signing.allow_unsigned)
        stations.append(station)
    loop = PitchLoop(table, controller, make_profile(scenario.profile), rate_sensors, schedule=gains)
    fc = FlightComputer(sim, loop, scenario, table, stations, vehicle,
                        engage_by_scenario=engage == "scenario", sim_system_id=sim_sysid, log=log)
    if shipped:
        fc.log(f"parameters: {len(stored)} read from the shipped set {params} ({shipped}); it is not "
               f"written: ground-station changes last until exit (--params FILE keeps them)")
    elif params:
        fc.param_store = ParamStore(params, table, fc.say)
        if fc.param_store.removed_temporaries:
            fc.log(f"parameters: removed {fc.param_store.removed_temporaries} temporary files of saves cut short")
        fc.log(f"parameters: {len(stored)} read from {params}" if stored else
               f"parameters: {params} holds none yet: defaults; saved there at the first change")
    return fc
