"""`python -m sim_stub`: same as the `sim-stub` console script."""

from sim_stub.cli import main

main()
