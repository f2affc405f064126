"""`python -m magcal`: the same command line as the `magcal` command."""

from magcal.cli import main

main()
