"""The core tests belong to the fast tier (`pytest -m fast`), but for the 200-encounter property test of the
safety filter (about 30 s of CPU alone: half the tier's budget), which runs with the whole suite."""

from tests.tiers import marking

pytest_collection_modifyitems = marking(__file__, "fast", leave_out={"test_random_encounters_never_breach"})
