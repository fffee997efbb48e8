"""The lockstep simulator tests belong to the fast tier (`pytest -m fast`), but for the short Monte Carlo (its
trials flown twice: a sixth of the tier's CPU budget), which runs with the whole suite; the other simulator tests
(offline paper, local minima, CLI) do not belong to it."""

from tests.tiers import marking

pytest_collection_modifyitems = marking(__file__, "fast", files={"test_lockstep.py"},
                                        leave_out={"test_a_short_seeded_monte_carlo_runs_and_repeats"})  # fmt: skip
