"""JAX's persistent compilation cache is on by default (issue 21, item 2): a second ``sphere-md run`` of the same
shapes loads the run loop from the cache instead of compiling it (read from JAX's own log, JAX_LOG_COMPILES);
SPHERE_MD_CACHE_DIR moves the folder, ``off`` or ``--no-cache`` turns it off."""

from __future__ import annotations

import os
import subprocess
import sys

from sphere_md import compile_cache

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUN = ["run", "--n", "10", "--radius", "4", "--steps", "200", "--no-progress"]
COMPILED = "Finished XLA compilation of jit(scan_records)"
LOADED = "Persistent compilation cache hit for 'jit_scan_records'"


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


def test_the_folder_is_chosen_from_the_environment(tmp_path):
    assert compile_cache.chosen_folder({"SPHERE_MD_CACHE_DIR": "off"}) is None
    assert compile_cache.chosen_folder({"SPHERE_MD_CACHE_DIR": ""}) is None
    assert compile_cache.chosen_folder({"SPHERE_MD_CACHE_DIR": str(tmp_path)}) == str(tmp_path)
    tag = compile_cache.machine_tag()
    assert compile_cache.chosen_folder({}) == os.path.join(os.path.expanduser("~"), ".cache", "sphere_md", "jax", tag)
    assert compile_cache.chosen_folder({"XDG_CACHE_HOME": str(tmp_path)}) == str(tmp_path / "sphere_md" / "jax" / tag)
    assert tag == compile_cache.machine_tag() and len(tag.split("-")[-1]) == 10
