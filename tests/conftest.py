import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Every test run uses its own face cache, never the user's."""
    os.environ["FXGEN_CACHE_DIR"] = str(tmp_path_factory.mktemp("fxgen-cache"))
    yield
