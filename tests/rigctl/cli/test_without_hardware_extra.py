"""The quick start installs no hardware extra: every command must import and the simulated
rig must run without nidaqmx, pyserial or python-can, and a command that needs one says
which extra to install."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from rigctl.studies.sweep import QUICK_SETS

# A finder that makes the hardware libraries missing, as on `pip install -e .`.
_BLOCK = textwrap.dedent("""
    import sys
    class _Missing:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("can", "serial", "nidaqmx"):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None
    sys.meta_path.insert(0, _Missing())
    from rigctl.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def _rigctl(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", _BLOCK, *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def test_a_simulated_session_runs_without_the_hardware_libraries(tmp_path):
    sets = [a for s in QUICK_SETS for a in ("--set", s)]
    out = _rigctl("run", "--clock", "virtual", "--duration", "0.05", "--out", str(tmp_path / "runs"),
                  "--quiet", *sets, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "No module named" not in out.stderr
    assert len(list((tmp_path / "runs").iterdir())) == 1


def test_a_hardware_command_names_the_extra_to_install(tmp_path):
    sets = [a for s in QUICK_SETS for a in ("--set", s)]
    out = _rigctl("emulate", "can", *sets, cwd=tmp_path)
    assert out.returncode != 0
    err = out.stderr.strip().splitlines()[-1]
    assert "'can'" in err and "rigctl[hardware]" in err and "Traceback" not in out.stderr
    out = _rigctl("run", "--set", "rig.backend=serial", "--set", "serial.port=/dev/null", "--out",
                  str(tmp_path / "runs"), *sets, cwd=tmp_path)
    assert out.returncode != 0 and "rigctl[hardware]" in out.stderr and "Traceback" not in out.stderr


def test_devices_says_which_library_each_hardware_backend_misses(tmp_path):
    out = _rigctl("devices", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    for heading, module in (("NI-DAQmx:", "nidaqmx"), ("serial ports:", "serial"), ("CAN interfaces:", "can")):
        part = out.stdout.split(heading, 1)[1].splitlines()[1]
        assert f"module {module!r} could not be imported" in part and "pip install 'rigctl[hardware]'" in part
