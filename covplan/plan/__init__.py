"""covplan.plan."""
