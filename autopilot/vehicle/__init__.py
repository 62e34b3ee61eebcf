"""The vehicle around the loop: the flight-computer process, its state and modes, and the parameter
file it keeps across restarts."""
