"""Suite-wide fixtures, and the helpers folder on the import path."""
import json
import os
import sys
from pathlib import Path

import pytest

# Shared test helpers (a plant backend, synthetic frames, an .rrd reader) are plain
# modules in tests/helpers, imported by name from test files in any folder.
sys.path.insert(0, str(Path(__file__).parent / "helpers"))


@pytest.fixture(autouse=True)
def switch_interval():
    """A real clock started and not finished leaves the interpreter's switch interval at a
    quarter of its period (rigctl.control.realtime.switch_interval_for): not into the next test."""
    old = sys.getswitchinterval()
    yield
    sys.setswitchinterval(old)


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


@pytest.fixture(scope="session")
def quick_paper_study(tmp_path_factory, film_table_cache):
    """One quick paper study for the suite: (its folder, its result). The study tests read
    it; the documented `rigctl study paper --quick` resumes it instead of running again."""
    from rigctl.studies.paper.study import run_paper_study  # after the cache folder is set

    out = tmp_path_factory.mktemp("paper")
    return out, run_paper_study(out, quick=True, executor="local:2", progress=False)


@pytest.fixture(scope="session")
def quick_identification(tmp_path_factory, film_table_cache):
    """One quick identification for the suite: (its folder, its results.json). The identify
    tests read it; the documented `rigctl study identify --quick` resumes it."""
    from rigctl.cli import main  # after the cache folder is set

    out = tmp_path_factory.mktemp("identify")
    assert main(["study", "identify", "--quick", "--out", str(out), "--executor", "local:2", "--quiet"]) == 0
    return out, json.loads((out / "results.json").read_text())
