"""``covplan agent`` and ``covplan watch``: the team as one process per agent over Eclipse
Zenoh, and the ground's observer. See the README section "covplan agent and covplan watch"."""
