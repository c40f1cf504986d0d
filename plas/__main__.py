"""`python -m plas ...` is the `plas` command."""

from plas.cli.train import main

main()
