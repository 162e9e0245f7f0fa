"""Every documented command runs: the ``examples:`` of each ``--help`` epilog and every
line of the fenced ``sh`` blocks of README.md and docs/*.md.

A ``rigctl`` command runs in-process through :func:`rigctl.cli.main`, in one shared
working folder (so relative outputs land there, ``rigctl runs`` lists what earlier
examples recorded and a study resumes where an earlier example left it), after the
substitutions of :data:`SUBSTITUTIONS`: the documented command, made short. A command
that exits non-zero or raises fails the test. What cannot run here is in
:data:`NOT_RUN`, with the reason; any other command (a new kind of shell line, say)
fails until it runs or is listed there. docs/architecture.md says how to keep an
example runnable.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
import shutil
import socket
from dataclasses import dataclass
from pathlib import Path

import pytest

from rigctl.cli import build_parser, main
from rigctl.studies.sweep import QUICK_SETS

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))

#: Commands that do not run in the suite: (pattern searched in the command, why).
NOT_RUN: tuple[tuple[str, str], ...] = (
    (r"^python3 -m venv ", "sets up a fresh environment; the suite runs in one"),
    (r"^\. \.venv/bin/activate$", "activates the environment the suite already runs in"),
    (r"^\.venv/bin/python tools/bench/", "a benchmark: minutes of measurement (docs/benchmarks.md)"),
    (r"^\.venv/bin/python - <<", "a grid-convergence measurement"),
    (r"^(\S+=\S+ )*dask (scheduler|worker) ", "starts a Dask cluster"),
    (r"--executor dask://", "needs a running Dask cluster"),
    (r"--viewer spawn", "opens a viewer window: needs a display"),
    (r"--viewer connect", "needs a running viewer"),
    (r"^rigctl emulate ", "serves an emulated device until stopped (tests/rigctl/operator/test_emulate.py)"),
    (r"serial\.port=/dev/pts/", "needs the emulated device of the example before it "
                                 "(tests/rigctl/operator/test_emulate.py runs the pair)"),
    (r"can\.channel=/dev/pts/", "needs the emulated device of the example before it "
                              "(tests/rigctl/operator/test_emulate.py runs the pair)"),
    (r"^rigctl ctl ", "sends a command to a running session (tests/rigctl/operator/test_control_socket.py "
                      "drives one from another process)"),
    (r"^rigctl console", "takes a terminal and a running session (tests/rigctl/operator/test_console.py drives "
                         "the console through textual's pilot)"),
    (r"--config config/(serial|can|nidaqmx)\.toml", "opens the rig's serial, CAN or NI-DAQmx device, which "
                                                   "this machine has not (the backends' tests emulate them)"),
)

#: How a documented command is made short (applied in this order; see the functions below).
SUBSTITUTIONS: tuple[tuple[str, str], ...] = (
    ("RUN, runs/RUN or a run folder name", "a run recorded for the examples (1 s, virtual clock)"),
    ("--viewer serve [ADDRESS]", "--viewer serve 127.0.0.1:<a free port>; a replay: --serve-for 0"),
    ("$(rigctl ...)", "the output of that command, run first"),
    ("rigctl run", "--clock virtual --duration 0.2 --quiet, and the coarse film grid and small table "
                   "(rigctl.studies.sweep.QUICK_SETS)"),
    ("rigctl study paper", "--quick; one output folder per set of --set overrides (so it resumes), the "
                           "suite's quick study for none"),
    ("rigctl study identify", "--quick --quiet; the suite's quick identification (it resumes)"),
    ("rigctl study quality", "--quick --duration 1 --window 0.5 --quiet, one output folder (its cases "
                             "resume); set points 80 99 um, roughness 0.4 um and A_D 50 N unless the "
                             "command gives its own"),
    ("rigctl tune", "--quick --budget 2 --duration 0.5"),
    ("rigctl analyse", "--quick"),
    ("rigctl identify", "--quick --quiet; --from RUN fits the suite's quick identification's run"),
    ("rigctl study robustness", "--quick --quiet, the suite's quick study (it resumes): its one rig for any --rig, "
                                "without the --set of QUICK_SETS (--quick sets them)"),
)


@dataclass(frozen=True)
class Example:
    where: str   # file:line, or the command whose --help shows it
    text: str    # the command as written (comment and line continuations removed)


def _sh_lines(path: Path):
    """(line number, command) of every command in the fenced sh blocks of a Markdown file."""
    lines = path.read_text().splitlines()
    i, in_sh = 0, False
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            in_sh = not in_sh and line.strip() in ("```sh", "```bash")
            i += 1
            continue
        if in_sh and line.strip():
            start, text = i + 1, line
            while text.rstrip().endswith("\\") and i + 1 < len(lines):
                i += 1
                text = text.rstrip()[:-1] + " " + lines[i].strip()
            heredoc = re.search(r"<<-?'?(\w+)'?", text)
            if heredoc:  # the body is the command's input, up to its terminator
                while i + 1 < len(lines) and lines[i + 1].strip() != heredoc.group(1):
                    i += 1
                i += 1
            yield start, text
        i += 1


def _strip_comment(text: str) -> str:
    return re.sub(r"\s+#.*$", "", text).strip()


def doc_examples() -> list[Example]:
    out = []
    for path in DOCS:
        for n, text in _sh_lines(path):
            out.append(Example(f"{path.relative_to(ROOT)}:{n}", _strip_comment(text)))
    return out


def help_examples() -> list[Example]:
    out = []
    todo = [("rigctl", build_parser())]
    while todo:
        name, parser = todo.pop(0)
        in_examples = False
        for line in (parser.epilog or "").splitlines():
            if line and not line[0].isspace():  # a heading: "examples:", "commands (SI values):", ...
                in_examples = line.rstrip().rstrip(":").lower() in ("example", "examples")
            elif in_examples and line.strip().startswith("rigctl "):
                out.append(Example(f"{name} --help", _strip_comment(line)))
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                todo += [(f"{name} {sub}", p) for sub, p in action.choices.items()]
    return out


EXAMPLES = doc_examples() + help_examples()


# ---------------------------------------------------------------- substitutions
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _set(argv: list[str], flag: str, *values: str) -> list[str]:
    """``argv`` with ``flag`` given ``values`` (replacing the flag's own values, if any)."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == flag:
            i += 1
            while i < len(argv) and not argv[i].startswith("--"):
                i += 1
            continue
        out.append(argv[i])
        i += 1
    return out + [flag, *values]


def _quick_sets() -> list[str]:
    return [a for s in QUICK_SETS for a in ("--set", s)]


def _without_sets(argv: list[str], sets: tuple[str, ...]) -> list[str]:
    """``argv`` without the ``--set KEY=VALUE`` pairs whose value is one of ``sets``."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--set" and i + 1 < len(argv) and argv[i + 1] in sets:
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def _sets(argv: list[str]) -> tuple[str, ...]:
    return tuple(argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--set")


@dataclass(frozen=True)
class Places:
    """What the substitutions point at: a recorded run, and the suite's quick paper study."""

    run_dir: Path
    paper_dir: Path
    identify_dir: Path
    plant_run: Path
    robustness_dir: Path


def shorten(argv: list[str], places: Places) -> list[str]:
    """The documented command ``argv`` (without ``rigctl``) made short (:data:`SUBSTITUTIONS`)."""
    run_dir = places.run_dir
    run_name = re.compile(r"^(runs/)?(RUN|\d{8}T\d{6}\.\d{3}Z_[0-9a-f]{6}\S*)$")
    argv = [str(run_dir) if run_name.match(a) else a for a in argv]
    if "--viewer" in argv:
        i = argv.index("--viewer")
        if argv[i + 1] == "serve":
            has_address = i + 2 < len(argv) and not argv[i + 2].startswith("--")
            argv[i + 1:i + 2 + has_address] = ["serve", f"127.0.0.1:{_free_port()}"]
            if argv[:1] == ["replay"]:
                argv = _set(argv, "--serve-for", "0")  # a served replay serves until Ctrl-C
    command = argv[:2] if argv[:1] in (["study"], ["model"]) else argv[:1]
    if command == ["run"]:
        argv = _set(_set(argv, "--clock", "virtual"), "--duration", "0.2") + ["--quiet"] + _quick_sets()
    elif command == ["study", "paper"]:
        argv = _set(argv, "--quick")
        sets = _sets(argv)
        argv = _set(argv, "--out", "studies/paper-" + re.sub(r"\W+", "_", "-".join(sets)) if sets
                    else str(places.paper_dir))
    elif command == ["study", "identify"]:
        argv = _set(_set(argv, "--quick"), "--out", str(places.identify_dir)) + ["--quiet"]
    elif command == ["study", "robustness"]:
        from rigctl.studies.robustness import QUICK_RIGS

        argv = _set(_set(_set(argv, "--quick"), "--out", str(places.robustness_dir)), "--rig", QUICK_RIGS[0])
        argv = _without_sets(argv, QUICK_SETS) + ["--quiet"]  # --quick sets them: the same study, resumed
    elif command == ["study", "quality"]:
        argv = _set(_set(_set(argv, "--quick"), "--duration", "1"), "--window", "0.5") + ["--quiet"]
        argv = _set(argv, "--out", "quality")  # one folder: the cases an earlier example ran resume
        for flag, values in (("--set-points-um", ("80", "99")), ("--roughness-um", ("0.4",)),
                             ("--amplitudes-N", ("50",))):
            if flag not in argv:
                argv = _set(argv, flag, *values)
    elif command == ["tune"]:
        argv = _set(_set(_set(argv, "--quick"), "--budget", "2"), "--duration", "0.5")
    elif command == ["analyse"]:
        argv = _set(argv, "--quick")
    elif command == ["identify"]:
        if "--from" in argv:
            argv[argv.index("--from") + 1] = str(places.plant_run)
        else:
            argv = _set(argv, "--quick")
        argv = argv + ["--quiet"]
    return argv


# ---------------------------------------------------------------- running them
@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """The folder every example runs in: a copy of config/ and a recorded run to replay."""
    ws = tmp_path_factory.mktemp("examples")
    shutil.copytree(ROOT / "config", ws / "config")
    return ws


@pytest.fixture(scope="module")
def places(workspace, quick_paper_study, quick_identification, quick_plant, quick_robustness) -> Places:
    root = workspace / "example-runs"
    argv = ["run", "--clock", "virtual", "--duration", "1", "--quiet", "--out", str(root), *_quick_sets()]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    (run,) = root.iterdir()
    return Places(run, quick_paper_study[0], quick_identification[0], Path(quick_plant[1].source["run"]),
                  quick_robustness[0])


_DONE: dict[tuple[str, ...], int] = {}


def _run(argv: list[str], places: Places) -> tuple[int, str]:
    """Run one ``rigctl`` command line (already split, without ``rigctl``); (exit code, stdout)."""
    expanded: list[str] = []
    for a in argv:
        if a.startswith("$(") and a.endswith(")"):
            code, out = _run(shlex.split(a[2:-1])[1:], places)
            assert code == 0, f"$({a[2:-1]}) exited {code}"
            expanded += out.split()
        else:
            expanded.append(a)
    argv = shorten(expanded, places)
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(argv)
    return code, stdout.getvalue()


def _words(text: str) -> list[str]:
    """Shell words, with ``$(...)`` kept as one word."""
    inner = re.findall(r"\$\([^)]*\)", text)
    for k, sub in enumerate(inner):
        text = text.replace(sub, f"__SUBST{k}__")
    words = shlex.split(text)
    return [re.sub(r"__SUBST(\d+)__", lambda m: inner[int(m.group(1))], w) for w in words]


@pytest.mark.parametrize("example", EXAMPLES, ids=[f"{e.where}: {e.text}" for e in EXAMPLES])
def test_documented_command_runs(example: Example, workspace, places, monkeypatch, capsys):
    for pattern, reason in NOT_RUN:
        if re.search(pattern, example.text):
            pytest.skip(reason)
    words = _words(example.text)
    assert words and words[0] == "rigctl", (
        f"{example.where}: {example.text!r} is neither a rigctl command nor listed in NOT_RUN with a reason")
    monkeypatch.chdir(workspace)
    key = tuple(shorten(words[1:], places)) if not any(w.startswith("$(") for w in words) else None
    if key is not None and _DONE.get(key) == 0:
        return  # the same command, already run by an example before this one
    code, _ = _run(words[1:], places)
    if key is not None:
        _DONE[key] = code
    assert code == 0, f"{example.where}: `{example.text}` exited {code}:\n{capsys.readouterr().err}"
