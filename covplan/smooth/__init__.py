"""covplan.smooth."""
