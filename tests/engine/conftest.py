"""The engine tests belong to the fast tier (`pytest -m fast`)."""

from tests.tiers import marking

pytest_collection_modifyitems = marking(__file__, "fast")
