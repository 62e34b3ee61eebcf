"""The ground-station side of the flight computer, one module per MAVLink protocol (as ArduPilot's
GCS_MAVLink and PX4's src/modules/mavlink split it); the contract is tabulated in ``docs/gcs.md``.

- ``station``: ``GroundStation``, one link: dispatch, addressed-to-us, control authority
  (``gcs_sysids``), refusals, STATUSTEXT; composes the handlers below.
- ``telemetry``: HEARTBEAT, SYS_STATUS, SYSTEM_TIME, HOME_POSITION and the loop's telemetry at their rates.
- ``params``: the parameter protocol (PARAM_REQUEST_LIST / READ, PARAM_SET) and the float32 wire value.
- ``commands_modes``: COMMAND_LONG / INT (arm, modes, message intervals, REQUEST_MESSAGE,
  AUTOPILOT_VERSION), SET_MODE, SET_ATTITUDE_TARGET.
- ``missions``, ``ftp``: answered empty (no mission, a NAK), so ground stations move on.
- ``timesync``: TIMESYNC requests answered with the flight computer's clock.
- ``signing``: which messages must be signed, and where unsigned control is unsafe.
"""
