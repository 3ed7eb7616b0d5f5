"""covplan.fly."""
