"""covplan export: the plan as autopilot missions, QGroundControl plans and map files."""
