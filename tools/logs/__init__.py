"""Logs as the tools read them: ``reader`` streams a tlog's records (with a diagnosis of damage),
``signals`` turns MAVLink messages, from a tlog or a live link, into named signals (pitch, rate,
command, PWM, mode, engagement, air data) and a flight into mode segments."""
