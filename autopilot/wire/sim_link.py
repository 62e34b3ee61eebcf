"""The autopilot's side of the sim link: sensor messages in, actuator frames out.

A sensor frame is SCALED_PRESSURE (and at display rate VFR_HUD) followed by ATTITUDE
with the same time_boot_ms; ATTITUDE completes it. VFR_HUD is display data: the latest
one fills the frame's airspeed, alt and climb, which the loop does not read.
Every field is checked before anything reaches the controller: non-finite or
out-of-range values reject the whole frame (counted by reason), and frames from any
system id but the simulator's are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.wire.frames import ActuatorCommand, SensorFrame, command_to_pwm_us
from autopilot.wire.link import MAVLINK, Link

SIM_SYSTEM_ID = 2
SIM_COMPONENT_ID = 1

# Plausible physical ranges, far wider than the envelope: a value outside is a bad sensor.
FIELD_RANGES = {
    "pitch_rad": (-math.pi / 2, math.pi / 2),
    "pitchspeed_rad_s": (-10.0, 10.0),
    "press_abs_hpa": (50.0, 1200.0),
    "press_diff_hpa": (0.0, 1000.0),
    "temperature_cdegc": (-9000, 6000),
}
_CHECKS = tuple(FIELD_RANGES.items())
"""(name, range) in the order ``SensorFrameDecoder.feed`` checks the fields."""
PRESSURE_MAX_AGE_MS = 200
_NO_HUD = (math.nan, math.nan, math.nan)
"""(airspeed, alt, climb) before a valid VFR_HUD has come."""


@dataclass
class SimLinkStats:
    frames: int = 0
    rejected: int = 0
    foreign: int = 0
    incomplete: int = 0


class SensorFrameDecoder:
    """Turns the sim link's messages into validated ``SensorFrame`` records."""

    def __init__(self, sim_system_id: int = SIM_SYSTEM_ID) -> None:
        self.sim_system_id = sim_system_id
        self.stats = SimLinkStats()
        self.reject_reasons: dict[str, int] = {}
        self._pressure = None
        self._hud = _NO_HUD

    def _reject(self, reason: str) -> None:
        self.stats.rejected += 1
        self.reject_reasons[reason] = self.reject_reasons.get(reason, 0) + 1

    def feed(self, msg) -> SensorFrame | None:
        """Consume one message; return a complete, valid frame when ATTITUDE closes one."""
        kind = msg.get_type()
        if kind not in ("ATTITUDE", "SCALED_PRESSURE", "VFR_HUD"):
            return None
        if msg.get_srcSystem() != self.sim_system_id:
            self.stats.foreign += 1
            return None
        if kind == "SCALED_PRESSURE":
            self._pressure = msg
            return None
        if kind == "VFR_HUD":
            hud = (msg.airspeed, msg.alt, msg.climb)
            self._hud = hud if all(math.isfinite(v) for v in hud) else _NO_HUD
            return None
        p = self._pressure
        if p is None or not 0 <= msg.time_boot_ms - p.time_boot_ms <= PRESSURE_MAX_AGE_MS:
            self.stats.incomplete += 1
            return None
        values = (msg.pitch, msg.pitchspeed, p.press_abs, p.press_diff, p.temperature)
        for (name, (lo, hi)), value in zip(_CHECKS, values, strict=True):
            if not lo <= value <= hi:  # False for NaN too
                self._reject(f"{name} {'not finite' if not math.isfinite(value) else 'out of range'}")
                return None
        airspeed, alt, climb = self._hud
        self.stats.frames += 1
        return SensorFrame(
            time_boot_ms=msg.time_boot_ms,
            pitch_rad=msg.pitch,
            pitchspeed_rad_s=msg.pitchspeed,
            press_abs_hpa=p.press_abs,
            press_diff_hpa=p.press_diff,
            temperature_cdegc=p.temperature,
            airspeed_m_s=airspeed,
            alt_m=alt,
            climb_m_s=climb,
        )


def send_actuator_frame(link: Link, time_boot_ms: int, command: ActuatorCommand, mode_flags: int,
                        theta_c_rad: float = 0.0, dtheta_c_rad_s: float = 0.0, servo_raw: bool = True) -> None:
    """HIL_ACTUATOR_CONTROLS answering the sensor frame at ``time_boot_ms``, then SERVO_OUTPUT_RAW
    if ``servo_raw``.

    controls[1] = u/0.446 rad, controls[2] = du/dt/0.446 rad (ramp over the frame),
    controls[3] = theta_c [rad], controls[4] = dtheta_c/dt [rad/s] (for the bridge's log);
    flags bit 0 = LOCKSTEP.
    """
    c_u, c_rate = command.to_controls()
    controls = [0.0] * 16
    controls[1], controls[2] = c_u, c_rate
    controls[3], controls[4] = float(theta_c_rad), float(dtheta_c_rad_s)
    msgs = [MAVLINK.MAVLink_hil_actuator_controls_message(time_boot_ms * 1000, controls, mode_flags, 1)]
    if servo_raw:
        msgs.append(MAVLINK.MAVLink_servo_output_raw_message(time_boot_ms * 1000 & 0xFFFFFFFF, 0, 1500,
                                                             command_to_pwm_us(command.u_rad),
                                                             1500, 1500, 1500, 1500, 1500, 1500))
    link.send_many(msgs)
