"""The one MAVLink dialect of the project: pymavlink's ``ardupilotmega``, MAVLink 2.

Chosen here, in code, once: every link, the signing check, the tlog reader, ``replay play``
and the monitor import ``MAVLINK`` from this module (through ``autopilot.wire.link``), never
a dialect of their own and never through pymavlink's ``MAVLINK_DIALECT``/``MAVLINK20``
environment variables.

Why ``ardupilotmega``: it is ``common`` plus ArduPilot's own messages (SENSOR_OFFSETS 150,
MEMINFO 152, AHRS 163, SIMSTATE 164, HWSTATUS 165, WIND 168, RANGEFINDER 173, AHRS2 178,
BATTERY2 181, AHRS3 182, EKF_STATUS_REPORT 193, ...), with the same CRC_EXTRA for every
``common`` message, so the autopilot's own wire protocol is unchanged, while a log of an
ArduPilot vehicle reads with none of its messages unknown. It is what pymavlink's
``mavutil`` and ``mavlogdump`` use by default (MAVProxy's ``all`` adds the dialects of other
vendors, which ArduPilot logs do not carry).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as MAVLINK  # noqa: N812 - a module used as a namespace

DIALECT = "ardupilotmega"
"""The dialect's name, as pymavlink's tools take it (``--dialect``)."""

__all__ = ["DIALECT", "MAVLINK"]
