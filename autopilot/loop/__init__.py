"""The pitch loop: from a sensor frame to a servo command (air data, gain schedule, command profile,
rate estimate, the law, the loss-of-control watchdog). No I/O, no clock of its own."""
