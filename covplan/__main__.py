"""`python -m covplan`: the same as the `covplan` command (and `python -m covplan.cli`)."""

from covplan.cli import main

main()
