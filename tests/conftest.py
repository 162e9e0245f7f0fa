"""Suite-wide fixtures, and the helpers folder on the import path."""
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

import pytest

# Shared test helpers (a plant backend, synthetic frames, an .rrd reader) are plain
# modules in tests/helpers, imported by name from test files in any folder.
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent / "helpers"))


#: Test files that read the suite's quick studies (session fixtures: the paper study, the
#: identification, the quality study, the plant's identification, the robustness study). In parallel (``-n auto``, ``--dist loadgroup``)
#: one worker runs them all, so each is made once, and it starts with them: the longest
#: group, taken last, would leave its worker running alone at the end.
STUDY_FILES = ("test_doc_examples.py", "test_doc_figures.py", "test_study_paper.py", "test_identify.py",
               "test_quality.py", "test_plant_identify.py", "test_sensitivity.py", "test_robustness.py")
#: Test files whose sessions keep real time (real-clock loops, emulated devices paced at
#: their line rate, processes on the other side of a pipe): one group, so that two of them
#: never share the machine's two CPUs; it starts on the other worker, beside the studies.
REAL_CLOCK_FILES = ("test_realtime.py", "test_emulate.py", "test_no_answer.py", "test_session.py",
                    "test_session_end.py", "test_console.py", "test_control_channel.py",
                    "test_control_socket.py", "test_warm_start.py", "test_playback.py")
#: Executor of the suite's quick studies: both CPUs alone, one where a second worker has the other.
STUDY_EXECUTOR = "local:1" if os.environ.get("PYTEST_XDIST_WORKER") else "local:2"


def _group(item) -> str:
    name = item.path.name
    if name in STUDY_FILES:
        return "studies"
    if name in REAL_CLOCK_FILES:
        return "real clock"
    return item.nodeid.split("::", 1)[0]


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist's ``loadgroup``: a test file is one group (its module fixtures, the
    processes and sessions it starts, are made once); the study files are one group, the
    real-clock files another, and those two start first."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(_group(item)))
    first = {"studies": 0, "real clock": 1}
    items.sort(key=lambda item: first.get(_group(item), 2))

from truths import IDENTIFY_TRUTH  # noqa: E402 (after the helpers folder is on the path)


@pytest.fixture(autouse=True)
def switch_interval():
    """A real clock started and not finished leaves the interpreter's switch interval at a
    quarter of its period (rigctl.control.realtime.switch_interval_for): not into the next test."""
    old = sys.getswitchinterval()
    yield
    sys.setswitchinterval(old)


def _film_model_digest() -> str:
    """A digest of the film model's sources: a table key names the configuration, not the
    code that solved it, so the suite keeps its tables per version of that code."""
    h = hashlib.sha256()
    for f in sorted((ROOT / "model").glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


@pytest.fixture(scope="session", autouse=True)
def film_table_cache(request, tmp_path_factory):
    """One film-table cache for the suite, away from the user's, that spawned sweep workers
    inherit through the environment: in pytest's cache folder (``.pytest_cache``), so the
    quick tables are built on the first run and loaded on the next ones (kept per version of
    the film model's code: another version's folder is removed), as numba keeps its compiled
    kernels. Without pytest's cache (``-p no:cacheprovider``), a temporary folder: shared by
    pytest-xdist's workers, each a process of its own (the cache's lock makes a table two
    workers need at once built once)."""
    name = f"film-tables-{_film_model_digest()}"
    cache = getattr(request.config, "cache", None)
    if cache is not None:
        d = Path(cache.mkdir(name))
        for other in d.parent.glob("film-tables-*"):
            if other != d:
                shutil.rmtree(other, ignore_errors=True)
    elif os.environ.get("PYTEST_XDIST_WORKER"):
        d = tmp_path_factory.getbasetemp().parent / name
        d.mkdir(exist_ok=True)
    else:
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
    return out, run_paper_study(out, quick=True, executor=STUDY_EXECUTOR, progress=False)


@pytest.fixture(scope="session")
def quick_quality_study(tmp_path_factory, film_table_cache):
    """One quick quality study for the suite: (its folder, its result). The quality tests and
    the check of docs/quality.md's quick table read it."""
    from rigctl.studies.quality.study import run_quality_study  # after the cache folder is set

    out = tmp_path_factory.mktemp("quality") / "q"
    return out, run_quality_study(out, quick=True, executor=STUDY_EXECUTOR, progress=False)


@pytest.fixture(scope="session")
def quick_identification(tmp_path_factory, film_table_cache):
    """One quick identification for the suite: (its folder, its results.json). The identify
    tests read it; the documented `rigctl study identify --quick` resumes it."""
    from rigctl.cli import main  # after the cache folder is set

    out = tmp_path_factory.mktemp("identify")
    assert main(["study", "identify", "--quick", "--out", str(out), "--executor", STUDY_EXECUTOR, "--quiet"]) == 0
    return out, json.loads((out / "results.json").read_text())




@pytest.fixture(scope="session")
def quick_plant(tmp_path_factory, film_table_cache):
    """One quick ``rigctl identify`` for the suite, on :data:`truths.IDENTIFY_TRUTH`: (its folder, its
    plant file). The identify tests read it; the documented ``rigctl identify --from RUN`` fits
    its run again."""
    from rigctl.cli import main  # after the cache folder is set
    from rigctl.config.plant_file import read_plant_file

    out = tmp_path_factory.mktemp("plant")
    sets = [a for s in IDENTIFY_TRUTH for a in ("--set", s)]
    assert main(["identify", "--quick", "--clock", "virtual", "--quiet", "--seed", "3", "--out", str(out), *sets]) == 0
    return out, read_plant_file(out / "plant.toml")


@pytest.fixture(scope="session")
def quick_robustness(tmp_path_factory, film_table_cache):
    """One quick ``rigctl study robustness`` for the suite: (its folder, its results.json). The
    study's tests read it; the documented commands resume it."""
    from rigctl.cli import main  # after the cache folder is set

    out = tmp_path_factory.mktemp("robustness")
    assert main(["study", "robustness", "--quick", "--out", str(out), "--executor", STUDY_EXECUTOR, "--quiet"]) == 0
    return out, json.loads((out / "results.json").read_text())
