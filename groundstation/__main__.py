"""``python -m groundstation``: the same command line as ``groundstation``."""

from groundstation.cli import main

main(prog_name="groundstation")
