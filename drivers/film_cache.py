"""The film tables on disk: built once per configuration, then read back.

``np.savez`` files in ``$RIGCTL_CACHE_DIR`` or ``~/.cache/rigctl/film-tables``, named
by :func:`model.film_table.table_key` (a hash of everything that changes the force);
written to a temporary file and renamed, so a killed build never leaves a corrupt
table behind; an unreadable or foreign file is rebuilt.
"""
from __future__ import annotations

import fcntl
import os
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
from tqdm import tqdm

from drivers.processes import CompileAhead, is_cached
from model.config import ModelConfig
from model.film_table import FilmTable, FilmTableSpec, ProgressCallback, table_key
from model.compile_ahead import SQUEEZE_KERNELS
from model.table_build import build_table


def default_cache_dir() -> Path:
    """``$RIGCTL_CACHE_DIR`` if set, else ``~/.cache/rigctl/film-tables``."""
    env = os.environ.get("RIGCTL_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "rigctl" / "film-tables"


def _file_mode() -> int:
    """The mode a new file gets from this process's umask (0o666 minus the umask).

    Reading the umask means setting it: done once, at import.
    """
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


#: Cached tables are readable as any file this process writes (a cache folder shared by
#: several users or a cluster's workers), not mkstemp's owner-only 0o600.
FILE_MODE = _file_mode()


def save_table(table: FilmTable, path: Path) -> None:
    """Write atomically: temporary file in the same folder, then ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            np.savez(
                f, key=np.array(table.key), spec=np.array(table.spec.model_dump_json()),
                speed_rad_s=table.speed_rad_s, h_m=table.h_m, supply_pressure_Pa=table.supply_pressure_Pa,
                z=table.z, force_N=table.force_N, power_loss_W=table.power_loss_W,
                max_temperature_C=table.max_temperature_C, hydrostatic_N=np.array(table.hydrostatic_N),
                omega_s=table.omega_s, build_time_s=table.build_time_s, not_converged=table.not_converged,
            )
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def load_table(path: Path, key: str) -> FilmTable | None:
    """The table cached at ``path`` if it is readable and has ``key``, else None."""
    try:
        with np.load(path, allow_pickle=False) as d:
            if str(d["key"]) != key:
                return None
            return FilmTable(
                spec=FilmTableSpec.model_validate_json(str(d["spec"])), key=key,
                speed_rad_s=float(d["speed_rad_s"]), h_m=d["h_m"], supply_pressure_Pa=d["supply_pressure_Pa"],
                z=d["z"], force_N=d["force_N"], power_loss_W=d["power_loss_W"],
                max_temperature_C=d["max_temperature_C"],
                hydrostatic_N=tuple(float(x) for x in d["hydrostatic_N"]),  # type: ignore[arg-type]
                omega_s=float(d["omega_s"]), build_time_s=float(d["build_time_s"]),
                not_converged=int(d["not_converged"]), built=False, path=path,
            )
    except (OSError, KeyError, ValueError, EOFError):
        return None


def squeeze_kernels_ahead(model_config: ModelConfig) -> CompileAhead | None:
    """The film table's squeeze kernels compiling in another process (:mod:`model.compile_ahead`)
    while a first build compiles the THD kernels here; not started when they are cached
    already. None for the JFO cavitation model, which does not use them."""
    if model_config.solver.cavitation == "jfo":
        return None
    return CompileAhead("model.compile_ahead").start(all(is_cached(k) for k in SQUEEZE_KERNELS))


def _build(model_config: ModelConfig, spec: FilmTableSpec, speed_rad_s: float | None,
           progress: ProgressCallback | bool | None, workers: int | None) -> FilmTable:
    """:func:`model.table_build.build_table`, with the squeeze kernels compiled ahead
    (:func:`squeeze_kernels_ahead`) and a tqdm bar on stderr for ``progress=True``."""
    compiling = squeeze_kernels_ahead(model_config)
    if progress is not True:
        return build_table(model_config, spec, speed_rad_s, progress or None, workers, compiling)
    with tqdm(total=spec.n_h * spec.n_p, desc="film table", unit="pt", file=sys.stderr, leave=False) as bar:
        return build_table(model_config, spec, speed_rad_s, lambda done, total: bar.update(1), workers, compiling)


def load_or_build(model_config: ModelConfig | None = None, spec: FilmTableSpec | None = None, *,
                  speed_rad_s: float | None = None, cache_dir: str | Path | None = None,
                  use_cache: bool = True, progress: ProgressCallback | bool | None = True,
                  workers: int | None = None) -> FilmTable:
    """The film table for this configuration: from the cache, or built and cached.

    Args:
        model_config: the film model (bearing, fluid, solver; the speed from operating).
        spec: the table's axes (default :class:`FilmTableSpec`).
        speed_rad_s: shaft speed, rad/s (default ``model_config.operating.speed_rad_s``).
        cache_dir: folder of cached tables (default :func:`default_cache_dir`).
        use_cache: False builds without reading or writing the cache.
        progress: a callback ``(done, total)``, True for a tqdm bar on stderr,
            False/None for silence.
        workers: solver threads of a build (default: one per CPU); the table does not
            depend on it, so it is not part of the key.
    """
    model_config = model_config or ModelConfig()
    spec = spec or FilmTableSpec()
    key = table_key(model_config, spec, speed_rad_s)
    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    path = folder / f"film-{key[:24]}.npz"
    if use_cache and path.exists():
        table = load_table(path, key)
        if table is not None:
            return table
    with _building(path if use_cache else None):
        # Another process may have built it while this one waited for the folder's lock.
        if use_cache and path.exists():
            table = load_table(path, key)
            if table is not None:
                return table
        table = _build(model_config, spec, speed_rad_s, progress, workers)
        if use_cache:
            try:
                save_table(table, path)
                table.path = path
            except OSError as exc:  # a read-only home must not stop a simulation
                print(f"warning: could not cache the film table at {path}: {exc}", file=sys.stderr)
    return table


@contextmanager
def _building(path: Path | None) -> Iterator[None]:
    """Hold ``path``'s build lock (a lock file beside it): two processes that need the same
    table (two sessions started together, a study's workers) build it once, the second
    loading what the first wrote. Without a writable folder, no lock: each builds its own."""
    if path is None:
        yield
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path.with_suffix(".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock
