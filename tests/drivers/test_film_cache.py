"""The film-table cache: hits, invalidation by a changed bearing or fluid, corrupt files."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import drivers.film_cache as film_cache
from drivers.film_cache import load_or_build
from model import ModelConfig
from model.film_table import FilmTableSpec, table_key
from model.table_build import build_table


@pytest.fixture(scope="module")
def coarse_model() -> ModelConfig:
    return ModelConfig(solver=dict(n_r=21, n_theta=32))


@pytest.fixture
def builds(monkeypatch) -> list:
    """The tables built from the solver during a test (the cache builds through build_table)."""
    built: list = []

    def counting_build(*args, **kwargs):
        table = build_table(*args, **kwargs)
        built.append(table)
        return table

    monkeypatch.setattr(film_cache, "build_table", counting_build)
    return built


def test_cache_hit_does_not_rebuild(tmp_path, coarse_model, builds):
    spec = FilmTableSpec.quick(n_h=6, n_p=4, n_v=5)
    before = len(builds)
    first = load_or_build(coarse_model, spec, cache_dir=tmp_path, progress=False)
    assert first.built and len(builds) == before + 1
    assert first.path is not None and first.path.exists()
    second = load_or_build(coarse_model, spec, cache_dir=tmp_path, progress=False)
    assert not second.built and len(builds) == before + 1
    np.testing.assert_array_equal(second.force_N, first.force_N)
    assert second.force(50e-6, 3000.0, 1e-3) == first.force(50e-6, 3000.0, 1e-3)
    assert not list(tmp_path.glob("*.tmp"))  # atomic write left no temporary behind
    assert first.path.stat().st_mode & 0o777 == film_cache.FILE_MODE  # not mkstemp's 0o600


def test_cache_invalidated_by_bearing_or_fluid_change(tmp_path, coarse_model, builds):
    spec = FilmTableSpec.quick(n_h=6, n_p=4, n_v=5)
    load_or_build(coarse_model, spec, cache_dir=tmp_path, progress=False)
    before = len(builds)
    changed = coarse_model.model_copy(deep=True)
    changed.fluid.viscosity_Pa_s = 2 * coarse_model.fluid.viscosity_Pa_s
    t2 = load_or_build(changed, spec, cache_dir=tmp_path, progress=False)
    assert t2.built and len(builds) == before + 1
    changed2 = coarse_model.model_copy(deep=True)
    changed2.bearing.taper_angle_deg = 0.3
    assert table_key(changed2, spec) != table_key(coarse_model, spec)
    # The operating film thickness does not change the table: same key.
    same = coarse_model.model_copy(deep=True)
    same.operating.film_thickness_m = 77e-6
    assert table_key(same, spec) == table_key(coarse_model, spec)


def test_corrupt_cache_file_is_rebuilt(tmp_path, coarse_model, builds):
    spec = FilmTableSpec.quick(n_h=6, n_p=4, n_v=5)
    t1 = load_or_build(coarse_model, spec, cache_dir=tmp_path, progress=False)
    t1.path.write_bytes(b"not a table")
    before = len(builds)
    t2 = load_or_build(coarse_model, spec, cache_dir=tmp_path, progress=False)
    assert t2.built and len(builds) == before + 1


def test_two_builders_of_one_table_build_it_once(tmp_path, coarse_model, builds):
    # Two sessions (or a study's workers, or the suite's) that need the same table at once:
    # the second waits on the folder's lock, then loads what the first wrote.
    spec = FilmTableSpec.quick(n_h=4, n_p=4, n_v=5)
    before = len(builds)
    with ThreadPoolExecutor(max_workers=2) as pool:
        tables = list(pool.map(lambda _: load_or_build(coarse_model, spec, cache_dir=tmp_path, progress=False),
                               range(2)))
    assert len(builds) == before + 1 and sorted(t.built for t in tables) == [False, True]
    np.testing.assert_array_equal(tables[0].force_N, tables[1].force_N)
