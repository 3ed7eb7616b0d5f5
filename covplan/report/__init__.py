"""covplan.report."""
