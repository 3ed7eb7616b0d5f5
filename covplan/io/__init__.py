"""covplan.io."""
