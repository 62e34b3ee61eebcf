"""The ground-station side of the flight computer, one module per MAVLink protocol (``station``,
``telemetry``, ``params``, ``commands_modes``, ``missions``, ``ftp``, ``timesync``, ``signing``),
as ArduPilot's GCS_MAVLink and PX4's mavlink module split it; the contract is in ``docs/gcs.md``.
Details: docs/gcs.md, section "Module notes: autopilot/gcs/__init__.py".
"""
