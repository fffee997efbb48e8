"""The engine's pure parts (failsafes, link delay judgement, response monitor, the control tick) belong to the fast
tier (`pytest -m fast`)."""

from tests.tiers import marking

pytest_collection_modifyitems = marking(__file__, "fast")
