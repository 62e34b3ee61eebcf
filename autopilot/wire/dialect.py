"""The one MAVLink dialect of the project: pymavlink's ``all``, MAVLink 2.

Chosen here, in code, once: every link, the signing check, the tlog reader, ``replay play``
and the monitor import ``MAVLINK`` from this module (through ``autopilot.wire.link``), never
a dialect of their own and never through pymavlink's ``MAVLINK_DIALECT``/``MAVLINK20``
environment variables.

Why ``all``: it holds the standard modes protocol (AVAILABLE_MODES 435, CURRENT_MODE 436,
AVAILABLE_MODES_MONITOR 437, still in ``development`` and so not in ``ardupilotmega``), which the
vehicle answers, and ``ardupilotmega`` whole: ``common`` plus ArduPilot's own messages (SENSOR_OFFSETS 150,
MEMINFO 152, AHRS 163, SIMSTATE 164, HWSTATUS 165, WIND 168, RANGEFINDER 173, AHRS2 178,
BATTERY2 181, AHRS3 182, EKF_STATUS_REPORT 193, ...), with the same id, fields and CRC_EXTRA
for every message of ``ardupilotmega`` (checked by ``tests/tools/logs/test_ardupilot_log.py``), so a log of
an ArduPilot vehicle reads with none of its messages unknown, as do logs of PX4 and the other
vendors whose dialects ``all`` includes.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import all as MAVLINK  # noqa: N812 - a module used as a namespace

DIALECT = "all"
"""The dialect's name, as pymavlink's tools take it (``--dialect``)."""

__all__ = ["DIALECT", "MAVLINK"]
