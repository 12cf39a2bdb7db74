"""JAX's persistent compilation cache is on by default (issue 21, item 2): a second ``sphere-md run`` of the same
shapes loads the run loop from the cache instead of compiling it (read from JAX's own log, JAX_LOG_COMPILES);
SPHERE_MD_CACHE_DIR moves the folder, ``off`` or ``--no-cache`` turns it off."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from sphere_md import compile_cache
from sphere_md.compile_cache import compile_time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUN = ["run", "--n", "10", "--radius", "4", "--steps", "200", "--no-progress"]
COMPILED = "Finished XLA compilation of jit(scan_records)"
LOADED = "Persistent compilation cache hit for 'jit_scan_records'"
TRACED = "Finished tracing scan_records_exported"


def _run(tmp_path, name, cache, *options):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE", "TF_CPP_MIN_LOG_LEVEL"))}
    env.update(JAX_PLATFORMS="cpu", JAX_LOG_COMPILES="1", SPHERE_MD_CACHE_DIR=cache)
    done = subprocess.run([sys.executable, "-m", "sphere_md", *options, *RUN, "--out", str(tmp_path / name)],
                          env=env, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stderr


def test_the_second_run_loads_the_run_loop_from_the_cache(tmp_path):
    cache = str(tmp_path / "cache")
    first = _run(tmp_path, "a.nc", cache)
    assert COMPILED in first and LOADED not in first and first.count("Persistent compilation cache hit") <= 1
    assert os.listdir(cache)
    second = _run(tmp_path, "b.nc", cache)
    # every program of the warm run came from the cache (JAX logs each as compiled, then as a cache hit)
    assert LOADED in second
    compiles = sum(line.startswith("Compiling jit(") for line in second.splitlines())
    assert compiles > 0 and second.count("Persistent compilation cache hit") == compiles
    assert "cpu_aot_loader" not in second      # jaxlib's spurious loader errors are kept off the user's screen
    # --no-cache: compiled again, the folder not read
    third = _run(tmp_path, "c.nc", cache, "--no-cache")
    assert COMPILED in third and "Persistent compilation cache hit" not in third
    # each file says what its run (the simulate call, placement before it apart) compiled, from jax.monitoring's
    # events: nothing when warm, the run loop among its loads; JAX's log of the whole process bounds the counts
    cold, warm, uncached = (_timing(tmp_path / name) for name in ("a.nc", "b.nc", "c.nc"))
    assert warm["programs_compiled"] == 0 and 0 < warm["programs_loaded"] <= compiles
    assert uncached["programs_loaded"] == 0
    assert 0 < uncached["programs_compiled"] <= third.count("Finished XLA compilation of ")
    assert 0 < cold["programs_compiled"] + cold["programs_loaded"] <= first.count("Finished XLA compilation of ")
    for t in (cold, warm, uncached):
        assert 0 <= t["compile_time_s"] and abs(t["compile_time_s"] + t["stepping_time_s"] - t["wall_time_s"]) < 0.05
    assert warm["compile_time_s"] < cold["compile_time_s"]
    # the traced programs are kept too (sphere_md.program_store): the warm run traced none of them, and the
    # stored program, the uncached plain jit and the loaded one step the same numbers bit for bit
    assert TRACED in first and TRACED not in second and TRACED not in third
    assert os.listdir(os.path.join(cache, "traced"))
    with xr.open_dataset(tmp_path / "a.nc") as a, xr.open_dataset(tmp_path / "b.nc") as b, \
            xr.open_dataset(tmp_path / "c.nc") as c:
        for other in (b, c):
            for name in ("kinetic_energy", "dissipated_energy", "theta", "phi"):
                if name in a:
                    np.testing.assert_array_equal(a[name].values, other[name].values)


def _timing(path) -> dict:
    import xarray as xr

    with xr.open_dataset(path) as ds:
        return {k: float(ds.attrs[k]) for k in (*compile_cache.TIMING_ATTRS, "wall_time_s")}


def test_compile_time_counts_what_a_block_compiles_and_nothing_after_it():
    """compile_cache.compile_time: a new program inside the block is one compilation with its time, a second call
    of it none; the listeners leave with the block."""
    import jax
    import jax.numpy as jnp

    def fresh(x):
        return jnp.cos(x) * 7.25 + jnp.sinh(x)

    one, two = jnp.full((3,), 1.0), jnp.full((3,), 2.0)       # made before: creating them compiles too
    f = jax.jit(fresh)
    with compile_time() as tally:
        f(one)
        f(two)
    assert tally.programs == 1 and tally.loaded == 0 and tally.seconds > 0
    seconds = tally.seconds
    jax.jit(lambda x: jnp.tanh(x) - 3.5)(one)      # after the block: not counted
    assert tally.programs == 1 and tally.seconds == seconds
    with compile_time() as again:
        f(two)
    assert again.programs == 0 and again.seconds == 0.0


def test_the_folder_is_chosen_from_the_environment(tmp_path):
    assert compile_cache.chosen_folder({"SPHERE_MD_CACHE_DIR": "off"}) is None
    assert compile_cache.chosen_folder({"SPHERE_MD_CACHE_DIR": ""}) is None
    assert compile_cache.chosen_folder({"SPHERE_MD_CACHE_DIR": str(tmp_path)}) == str(tmp_path)
    tag = compile_cache.machine_tag()
    assert compile_cache.chosen_folder({}) == os.path.join(os.path.expanduser("~"), ".cache", "sphere_md", "jax", tag)
    assert compile_cache.chosen_folder({"XDG_CACHE_HOME": str(tmp_path)}) == str(tmp_path / "sphere_md" / "jax" / tag)
    assert tag == compile_cache.machine_tag() and len(tag.split("-")[-1]) == 10


def test_compile_seconds_are_the_union_of_the_events_intervals():
    tally = compile_cache.CompileTally(intervals=[(1.0, 3.0), (0.0, 2.0), (5.0, 6.0), (5.2, 5.5)])
    assert tally.seconds == pytest.approx(4.0) and tally.busy_seconds == pytest.approx(5.3)
    assert tally.as_attrs(10.0)["stepping_time_s"] == pytest.approx(6.0)
