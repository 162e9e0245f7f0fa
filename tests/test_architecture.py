"""The rule of the house (docs/architecture.md), checked on every run of the suite.

The import contracts live in pyproject.toml ([tool.importlinter]); a module that
imports against the direction of the layers, or a tick that reaches past the rig
interface, breaks them. Imports sit at the top of a module, where they show the graph:
inside a function only to keep an optional dependency optional, marked as such.
"""
from __future__ import annotations

import ast
from pathlib import Path

from importlinter.cli import lint_imports

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rigctl", "drivers", "model")


def test_the_import_contracts_hold():
    assert lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True) == 0


def _function_imports(path: Path) -> list[tuple[int, str]]:
    lines = path.read_text().splitlines()
    found = []
    for node in ast.walk(ast.parse("\n".join(lines))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)) and "optional" not in lines[sub.lineno - 1]:
                    found.append((sub.lineno, lines[sub.lineno - 1].strip()))
    return found


def test_imports_sit_at_the_top_of_modules():
    bad = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            bad += [f"{path.relative_to(ROOT)}:{n}: {text}" for n, text in _function_imports(path)]
    assert not bad, ("imports inside functions (move them to the top, or mark an optional dependency "
                     "with a comment saying so):\n" + "\n".join(bad))


def test_no_source_file_is_over_500_lines():
    # A file past 500 lines is doing more than one job: split it by job.
    long = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            n = len(path.read_text().splitlines())
            if n > 500:
                long.append(f"{path.relative_to(ROOT)}: {n} lines")
    assert not long, "source files over 500 lines:\n" + "\n".join(long)


def test_tests_import_helpers_never_other_test_modules():
    # A test module imported by another runs its module-level setup twice and ties the two
    # files together; what several test files share lives in tests/helpers.
    bad = []
    for path in sorted((ROOT / "tests").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            bad += [f"{path.relative_to(ROOT)}:{node.lineno}: {n}" for n in names
                    if n.split(".")[-1].startswith("test_") or n.startswith("tests.rigctl")]
    assert not bad, "test modules imported by others (move what they share to tests/helpers):\n" + "\n".join(bad)


def test_every_error_of_the_application_derives_from_the_one_root():
    # An error class of rigctl or drivers reaches drivers.errors.RigctlError through its bases
    # (read from the sources: nothing imported), so the command line maps it to an exit status
    # without a list of every room's errors. The film model is a library of its own.
    bases: dict[str, list[str]] = {}
    for package in ("rigctl", "drivers"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ClassDef) and node.name.endswith("Error"):
                    bases[node.name] = [b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases]

    def rooted(name: str, seen: frozenset = frozenset()) -> bool:
        return name == "RigctlError" or any(rooted(b, seen | {name}) for b in bases.get(name, ()) if b not in seen)

    assert len(bases) > 15
    loose = sorted(n for n in bases if not rooted(n))
    assert not loose, f"error classes outside the root drivers.errors.RigctlError: {loose}"


def test_every_module_of_rigctl_is_in_a_room():
    # The top of rigctl/ holds its __init__.py and at most two modules; the rest is in rooms.
    top = sorted(p.name for p in (ROOT / "rigctl").glob("*.py") if p.name != "__init__.py")
    assert len(top) <= 2, f"modules at the top of rigctl/ (put them in a room): {top}"
