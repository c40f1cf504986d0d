"""`python -m plas` is the `plas` command."""

from plas.app import main

main()
