"""The operator's tests' shared fixture: the quick film table, built before a real clock runs."""
import pytest

from quick_session import session


@pytest.fixture(scope="session")
def warm_table(tmp_path_factory):
    session(tmp_path_factory.mktemp("warm"), "loop.duration_s=0.01")  # the film table, before the clock matters
