"""The bridge's side of the sim link: sensor frames out, actuator frames in."""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.wire.frames import ActuatorCommand, SensorFrame
from autopilot.wire.link import MAVLINK, Link


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class ActuatorFrame:
    """A decoded HIL_ACTUATOR_CONTROLS: which frame it answers and the command."""

    time_usec: int
    command: ActuatorCommand
    theta_c_rad: float
    dtheta_c_rad_s: float
    mode: int


def run0(x) -> float:
    """Run 0's value as a float: a frame field is a float (one run) or an (n_runs,) array."""
    return x if type(x) is float else float(x[0]) if hasattr(x, "__len__") else float(x)


def send_sensor_frame(link: Link, frame: SensorFrame, before: list | None = None, hud: bool = True) -> None:
    """SCALED_PRESSURE, VFR_HUD if ``hud``, then ATTITUDE (which completes the frame), for run 0,
    in one write; ``before`` are messages to put first in the same write."""
    ms = int(frame.time_boot_ms)
    msgs = [*before] if before else []
    msgs.append(MAVLINK.MAVLink_scaled_pressure_message(
        ms, run0(frame.press_abs_hpa), run0(frame.press_diff_hpa), int(run0(frame.temperature_cdegc)), 0))
    if hud:
        msgs.append(MAVLINK.MAVLink_vfr_hud_message(
            run0(frame.airspeed_m_s), run0(frame.airspeed_m_s), 0, 0, run0(frame.alt_m), run0(frame.climb_m_s)))
    msgs.append(MAVLINK.MAVLink_attitude_message(ms, 0.0, run0(frame.pitch_rad), 0.0, 0.0, run0(frame.pitchspeed_rad_s),
                                                 0.0))
    link.send_many(msgs)


def true_state_messages(time_usec: int, theta_rad: float, q_rad_s: float, v_rad: float, alt_m: float) -> list:
    """The simulator's truth for this frame, before its sensor frame: SIM_STATE (true pitch and
    pitch rate, as ArduPilot's SITL sends it) and ACTUATOR_OUTPUT_STATUS (actuator[0] = servo
    output v [rad]). The autopilot ignores both; they make its tlog a complete record for
    ``pitchloop report``."""
    half = 0.5 * theta_rad
    actuators = [0.0] * 32
    actuators[0] = v_rad
    return [MAVLINK.MAVLink_sim_state_message(
                math.cos(half), 0.0, math.sin(half), 0.0, 0.0, theta_rad, 0.0, 0.0, 0.0, 0.0,
                0.0, q_rad_s, 0.0, 0.0, 0.0, alt_m, 0.0, 0.0, 0.0, 0.0, 0.0),
            MAVLINK.MAVLink_actuator_output_status_message(time_usec, 1, actuators)]


def send_true_state(link: Link, time_usec: int, theta_rad: float, q_rad_s: float, v_rad: float,
                    alt_m: float) -> None:
    """``true_state_messages`` sent on their own."""
    link.send_many(true_state_messages(time_usec, theta_rad, q_rad_s, v_rad, alt_m))


def decode_actuator_frame(msg) -> ActuatorFrame | None:
    """The command in a HIL_ACTUATOR_CONTROLS, or None if it is not one or not finite."""
    if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
        return None
    c = msg.controls
    c_u, c_rate, theta_c, dtheta_c = c[1], c[2], c[3], c[4]
    if not (-1.0 <= c_u <= 1.0 and math.isfinite(c_rate) and math.isfinite(theta_c) and math.isfinite(dtheta_c)):
        return None
    return ActuatorFrame(msg.time_usec, ActuatorCommand.from_controls(c_u, c_rate), theta_c, dtheta_c, msg.mode)
