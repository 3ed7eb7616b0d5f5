"""Stage 4, `covplan fly`: MAVLink streaming to PX4 and ArduPilot, the simulated fleet, frames
and the flight folder."""
