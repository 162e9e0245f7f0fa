"""The light clients: what `rigctl ctl` and `rigctl console` load to start (nothing of the
rig), and a command line that registers its commands by import path."""
import argparse
import json
import subprocess
import sys

import pytest

from rigctl.cli import build_parser, main
from rigctl.cli.commands import COMMANDS, HELP
from rigctl.control.frame import Mode
from rigctl.operator import dispatch
from rigctl.operator.words import MODES, QUERIES, USAGE, parse

#: What a light client must not load: the compiled loop, the film model, the recorder,
#: the viewer, the plots, the configuration's schema.
HEAVY = ("numba", "numpy", "scipy", "rerun", "matplotlib", "pyarrow", "pydantic", "tqdm", "model",
         "rigctl.control", "rigctl.session.run", "rigctl.data.run_folder", "drivers.backends")


#: Runs one command line in a fresh interpreter and prints what it imported (sys.modules).
_PROBE = """
import json, sys
from rigctl.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)))
"""


def started_modules(*args: str) -> set[str]:
    """The modules ``rigctl ARGS`` imported, in a process of its own."""
    r = subprocess.run([sys.executable, "-c", _PROBE, *args], capture_output=True, text=True, timeout=120)
    return set(json.loads(r.stdout.splitlines()[-1]))


def heavy_in(names: set[str]) -> list[str]:
    return sorted(n for n in names if any(n == h or n.startswith(h + ".") for h in HEAVY))


def test_ctl_starts_with_the_socket_and_the_command_words_only(tmp_path):
    names = started_modules("ctl", "--root", str(tmp_path), "status")  # no session: it says so, exit 2
    assert heavy_in(names) == []
    assert "textual" not in names
    assert {"rigctl.operator.client", "rigctl.operator.words", "rigctl.cli.ctl"} <= names
    # Only its own command's module; the others are names in a table.
    assert not [n for n in names if n.startswith("rigctl.cli.") and n not in
                ("rigctl.cli.ctl", "rigctl.cli.commands", "rigctl.cli.errors")]


def test_the_console_starts_with_textual_and_nothing_of_the_rig(tmp_path):
    names = started_modules("console", "--help")
    assert heavy_in(names) == [] and "textual.app" in names


def test_rigctl_help_lists_every_command_without_importing_one(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    for name, help_line in HELP.items():
        assert f"{name} {' '.join(help_line.split())}" in out, name


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_has_its_help(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    assert f"usage: rigctl {name}" in capsys.readouterr().out


def test_the_full_parser_takes_each_line_of_help_from_the_table():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert [a.dest for a in sub._choices_actions] == list(COMMANDS)
    assert {a.dest: a.help for a in sub._choices_actions} == HELP


def test_the_words_know_what_the_loop_knows():
    assert MODES == tuple(m.label for m in Mode)
    # Every word that is not a query goes to the loop.
    for word in set(USAGE) - QUERIES:
        argv = {"set-point": ["set-point", "9e-5"], "ramp": ["ramp", "9e-5", "1e-6"], "mode": ["mode", "manual"],
                "valve": ["valve", "1"], "pump": ["pump", "on"], "gains": ["gains", "1", "2", "3"],
                "mark": ["mark", "x"], "fault": ["fault", "probe_drift", "channel=gap_1", "rate_per_s=1e-6"]
                }.get(word, [word])
        sent = []

        class Loop:
            def __getattr__(self, method):
                return lambda *a, **kw: sent.append((method, kw["source"]))

            def inject_fault(self, keys, source):
                sent.append(("inject_fault", source))

        dispatch.submit(Loop(), parse(argv), "socket")
        assert sent and sent[0][1] == "socket", word
