"""`python -m covplan.cli`: the same as the `covplan` command."""

from covplan.cli import main

main()
