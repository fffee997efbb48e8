"""The lockstep simulator tests belong to the fast tier (`pytest -m fast`); the other simulator tests do not."""

from tests.tiers import marking

pytest_collection_modifyitems = marking(__file__, "fast", files={"test_lockstep.py"})
