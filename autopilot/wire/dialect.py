"""The one MAVLink dialect of the project: pymavlink's ``all``, MAVLink 2.

Chosen here, in code, once: every link, the tlog reader, replay and the monitor import
``MAVLINK`` from this module, never through pymavlink's environment variables.
Details: docs/sim_link.md, section "Module notes: autopilot/wire/dialect.py".
"""

from __future__ import annotations

from pymavlink.dialects.v20 import all as MAVLINK  # noqa: N812 - a module used as a namespace

DIALECT = "all"
"""The dialect's name, as pymavlink's tools take it (``--dialect``)."""

__all__ = ["DIALECT", "MAVLINK"]
