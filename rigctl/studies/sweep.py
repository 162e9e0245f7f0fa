"""Sweeps: lists of independent sessions run through a ``concurrent.futures`` executor.

A sweep is a list of :class:`Case` (a name and ``--set`` overrides on a base
configuration). Each case runs as an ordinary recorded session on the virtual clock
(the same loop and simulated rig as ``rigctl run``) and leaves a run folder under
``OUT/<case name>/``, so a sweep can be resumed (a case whose run folder closed cleanly
with the same base configuration, overrides and seed, recorded in its ``case.json``, is not
run again: a study folder never mixes sizes or settings) and each of its runs replayed.

Executors: local processes by default (``local`` or ``local:N``); ``dask://HOST:PORT``
runs the cases on an existing Dask distributed cluster (``pip install -e '.[cluster]'``),
through ``Client.get_executor()``.
"""
from __future__ import annotations

import concurrent.futures as cf
import itertools
import json
import multiprocessing
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from tqdm import tqdm

from drivers.errors import RigctlError
from rigctl.config.loading import ConfigError
from rigctl.config.rig import load_rig_config
from rigctl.session.run import run_session
from rigctl.studies.simulated import film_table, sim_config

#: ``--quick`` overrides shared by the studies, ``tune`` and ``analyse``: a coarse film grid
#: and a small film table (seconds to build); the same loop and the same physics.
QUICK_SETS: tuple[str, ...] = (
    "solver.n_r=21", "solver.n_theta=32",
    "sim.table.n_h=14", "sim.table.n_p=6", "sim.table.n_v=15", "sim.table.h_min_m=8e-6",
)

#: The paper's ATHB loop, which the studies of the paper run: its PID on one probe, with
#: a 10 kPa/V valve (docs/study.md). The rig's default law is the observer law.
PAPER_LOOP: tuple[str, ...] = ('control.law="pid"', 'estimator.mode="sensor"', "sim.valve_gain_Pa_per_V=1e4",
                               "sim.initial_valve_voltage_V=0.299", "control.passive_valve_voltage_V=0.299")


@dataclass(frozen=True)
class Case:
    """One session of a sweep.

    Attributes:
        name: unique in the sweep; the case's folder name under the sweep's root.
        overrides: ``section.key=value`` overrides on the base configuration.
        seed: seed of the simulated rig (None: the configuration's).
        tags: free data carried to the result (e.g. the swept values).
        config: the case's own base configuration file (None: the sweep's), so one sweep
            can hold cases of several configurations.
    """

    name: str
    overrides: tuple[str, ...] = ()
    seed: int | None = None
    tags: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    config: str | None = None


class CaseError(RigctlError, RuntimeError):
    """A case of a sweep failed; the message names the case and the cause.

    Attributes:
        case: the :class:`Case` that failed.
    """

    def __init__(self, case: Case, cause: BaseException) -> None:
        self.case = case
        super().__init__(f"case {case.name!r} failed: {type(cause).__name__}: {cause}")


@dataclass
class CaseResult:
    """What a finished case left: its run folder, summary and tags."""

    case: Case
    run_dir: Path
    summary: dict[str, Any]
    resumed: bool = False


#: In each run folder of a sweep: what it was made with (a run of other settings is not resumed).
CASE_FILE = "case.json"


def case_settings(case: Case, config_path: str | None) -> dict[str, Any]:
    """What makes a case's run: its base configuration, overrides and seed."""
    base = case.config or config_path
    return {"config": None if base is None else str(Path(base).resolve()), "overrides": list(case.overrides),
            "seed": case.seed}


def _clean_run(case_root: Path, settings: dict[str, Any] | None = None) -> Path | None:
    """The case's run folder if one closed cleanly (newest first), made with ``settings``
    (the case's :func:`case_settings`): a folder left by a study of another size or other
    settings is never taken for this one's (its runs are run again, beside it)."""
    if not case_root.is_dir():
        return None
    for run in sorted(case_root.iterdir(), reverse=True):
        if not run.is_dir():
            continue
        if settings is not None:
            try:
                made_with = json.loads((run / CASE_FILE).read_text())
            except (OSError, ValueError):
                made_with = None
            if made_with != settings:
                continue
        s = run / "summary.json"
        if s.is_file():
            try:
                summary = json.loads(s.read_text())
            except ValueError:
                continue
            if summary.get("clean_close") and summary.get("exit") == "ok":
                return run
    return None


def run_case(config_path: str | None, case: Case, out_root: str) -> tuple[str, dict[str, Any]]:
    """Run one case (in a worker process); returns (run folder, summary)."""
    root = Path(out_root) / case.name
    sets = list(case.overrides) + ['loop.clock="virtual"', f"recording.root={json.dumps(str(root))}"]
    cfg, raw = load_rig_config(case.config or config_path, sets)
    res = run_session(cfg, raw, seed=case.seed, progress=False)
    if res.interrupted:
        raise KeyboardInterrupt(case.name)
    # What the run was made with: only a sweep of the same settings resumes it.
    (res.run_dir / CASE_FILE).write_text(json.dumps(case_settings(case, config_path), indent=2))
    return str(res.run_dir), res.summary


def make_executor(spec: str | None = None, max_workers: int | None = None,
                  connect_timeout_s: float = 10.0) -> cf.Executor:
    """``local`` / ``local:N`` (processes) or ``dask://HOST:PORT`` (an existing cluster).

    ``connect_timeout_s``: how long to try to reach a Dask scheduler, s.
    """
    spec = spec or "local"
    if spec.startswith("dask://"):
        try:
            from distributed import Client  # optional: the cluster extra
        except ImportError:
            raise ConfigError(
                f"--executor {spec}: needs dask distributed (pip install -e '.[cluster]')"
            ) from None
        address = "tcp://" + spec.removeprefix("dask://")
        try:
            client = Client(address, timeout=f"{connect_timeout_s}s")
        except OSError as e:
            raise ConfigError(f"--executor {spec}: cannot reach the Dask scheduler at {address}: {e}") from None
        ex = client.get_executor()
        ex._rigctl_client = client  # closed with the executor by run_sweep
        return ex
    if spec == "local" or spec.startswith("local:"):
        n = max_workers
        if spec.startswith("local:"):
            try:
                n = int(spec.split(":", 1)[1])
            except ValueError:
                n = 0
            if n < 1:
                raise ConfigError(f"--executor {spec}: the worker count must be a positive integer, e.g. local:2")
        # Workers are fresh interpreters: the loop's threads must not be forked.
        return cf.ProcessPoolExecutor(max_workers=n or os.cpu_count() or 1,
                                      mp_context=multiprocessing.get_context("spawn"))
    raise ConfigError(f"--executor {spec!r}: allowed: local, local:N or dask://HOST:PORT")


def close_executor(ex: cf.Executor) -> None:
    """Shut an executor of :func:`make_executor` down (cancelling what has not started)."""
    if isinstance(ex, cf.ProcessPoolExecutor):
        ex.shutdown(wait=True, cancel_futures=True)
    else:
        ex.shutdown(wait=True)
    client = getattr(ex, "_rigctl_client", None)
    if client is not None:
        client.close()


def prepare_tables(config_path: str | None, cases: Sequence[Case]) -> None:
    """Build each distinct film table once, here, before the workers would race to build it."""
    seen = set()
    for case in cases:
        cfg, _ = load_rig_config(case.config or config_path, list(case.overrides))
        if cfg.rig.backend != "sim":
            continue
        sim = sim_config(cfg)
        key = (cfg.model_part().model_dump_json(exclude={"bearing": {"roughness_m"}}), sim.table.model_dump_json())
        if key in seen:
            continue
        seen.add(key)
        film_table(cfg, sim, progress=True)


def run_sweep(
    cases: Sequence[Case],
    out_root: str | Path,
    *,
    config_path: str | None = None,
    executor: str | cf.Executor | None = None,
    max_workers: int | None = None,
    progress: bool = True,
    desc: str = "cases",
    on_result: Callable[[CaseResult], None] | None = None,
) -> list[CaseResult]:
    """Run every case (resuming finished ones) and return their results in case order.

    ``executor``: a spec for :func:`make_executor` (the sweep makes and closes it), or an
    executor the caller made with it and closes with :func:`close_executor` (several
    sweeps then share its worker processes). A failing case raises :class:`CaseError`
    naming it (the others still running are cancelled; the finished ones keep their run
    folders and are resumed next time).
    """
    names = [c.name for c in cases]
    if len(set(names)) != len(names):
        raise ValueError(f"case names must be unique: {names}")
    out = Path(out_root)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, CaseResult] = {}
    todo = []
    for c in cases:
        settings = case_settings(c, config_path)
        done = _clean_run(out / c.name, settings)
        if done is not None:
            results[c.name] = CaseResult(c, done, json.loads((done / "summary.json").read_text()), resumed=True)
        else:
            todo.append(c)
    bar = None
    if progress:
        bar = tqdm(total=len(cases), initial=len(cases) - len(todo), desc=desc, unit="case", file=sys.stderr)
    if todo:
        prepare_tables(config_path, todo)
        own = not isinstance(executor, cf.Executor)
        ex = make_executor(executor, max_workers) if own else executor
        futures: dict[cf.Future, Case] = {}
        try:
            for c in todo:
                futures[ex.submit(run_case, config_path, c, str(out))] = c
            for fut in cf.as_completed(futures):
                c = futures[fut]
                try:
                    run_dir, summary = fut.result()
                except Exception as e:  # noqa: BLE001 -- any worker failure, named by its case
                    # The remaining cases are cancelled by the shutdown below; their
                    # finished run folders stay, so a rerun resumes them.
                    raise CaseError(c, e) from e
                r = CaseResult(c, Path(run_dir), summary)
                results[c.name] = r
                if on_result is not None:
                    on_result(r)
                if bar is not None:
                    bar.update(1)
        finally:
            if own:
                close_executor(ex)
            else:
                for fut in futures:
                    fut.cancel()
    if bar is not None:
        bar.close()
    return [results[c.name] for c in cases]


def cases_grid(prefix: str, axes: dict[str, Iterable[Any]], fixed: Sequence[str] = (), seed: int | None = None) -> list[Case]:
    """The Cartesian product of ``axes`` (dotted key -> values) as cases."""
    keys = list(axes)
    out = []
    for values in itertools.product(*(list(axes[k]) for k in keys)):
        tag = dict(zip(keys, values))
        name = prefix + "_" + "_".join(f"{k.split('.')[-1]}={_fmt(v)}" for k, v in tag.items())
        sets = tuple(fixed) + tuple(f"{k}={json.dumps(v)}" for k, v in tag.items())
        out.append(Case(name, sets, seed, tag))
    return out


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)
