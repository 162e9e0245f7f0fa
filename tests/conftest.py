"""Suite-wide fixtures."""
import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def film_table_cache(tmp_path_factory):
    """One film-table cache for the whole run, away from the user's: the quick tables are
    built once and shared; spawned sweep workers inherit it through the environment."""
    d = tmp_path_factory.mktemp("film-tables")
    old = os.environ.get("RIGCTL_CACHE_DIR")
    os.environ["RIGCTL_CACHE_DIR"] = str(d)
    yield d
    if old is None:
        os.environ.pop("RIGCTL_CACHE_DIR", None)
    else:
        os.environ["RIGCTL_CACHE_DIR"] = old
