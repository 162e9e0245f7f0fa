"""``pip install .`` without ``-e`` works: the wheel carries the packages and the default
configurations, and the console script runs a session from a folder with no checkout."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from rigctl.studies.sweep import QUICK_SETS

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The wheel built from this checkout, installed (without its dependencies, which the
    test environment has) into a folder of its own."""
    wheels = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    "-w", str(wheels), str(ROOT)], check=True, cwd=wheels, capture_output=True)
    (wheel,) = wheels.glob("rigctl-*.whl")
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                    str(wheel)], check=True, capture_output=True)
    return target


def test_installed_wheel_runs_a_session_away_from_the_checkout(installed, tmp_path):
    # PYTHONPATH puts the installed copy ahead of the editable one of the test environment.
    env = dict(os.environ, PYTHONPATH=str(installed))
    where = subprocess.run([sys.executable, "-c", "import rigctl, rigctl.defaults; print(rigctl.__file__)"],
                           env=env, cwd=tmp_path, capture_output=True, text=True, check=True)
    assert Path(where.stdout.strip()).is_relative_to(installed)
    sets = [a for s in QUICK_SETS for a in ("--set", s)]
    out = subprocess.run([str(installed / "bin" / "rigctl"), "run", "--clock", "virtual", "--duration", "0.2",
                          "--quiet", *sets], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "run folder:" in out.stdout and (tmp_path / "runs").is_dir()
