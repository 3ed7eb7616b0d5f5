"""covplan.extract."""
