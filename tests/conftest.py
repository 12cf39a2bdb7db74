"""Test configuration: the JAX CPU backend in float64 (validation tolerances are tight).

The float32 default of the package is exercised through the CLI tests, which run without --x64.
A persistent compilation cache in the repository (.jax_cache, git-ignored) saves recompiling the same
programs across test processes; SPHERE_MD_JAX_CACHE names another folder (an empty one measures a cold run,
as on CI's fresh clone).
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The tests' XLA CPU pipeline: the legacy elemental kernels instead of the fusion emitters.  The suite is mostly
# compilation of small programs, which this makes ~23 % faster (test_neighbors + test_integrators + test_ablations
# on two workers: 302 -> 233 s, 2026-12-24); the package's default (what users run) keeps the fusion emitters,
# which step large systems faster (N = 16 000: 2.26 vs 3.43 ms a step).  tests/test_xla_pipeline.py checks that a
# run under the default pipeline gives the tests' numbers.  Set here, before jax starts, so that every child
# process a test starts (CLI runs, notebook kernels) inherits it.  SPHERE_MD_TEST_XLA=default keeps the default.
TEST_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"
if os.environ.get("SPHERE_MD_TEST_XLA") != "default" and TEST_XLA_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAG}".strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
CACHE = os.environ.get("SPHERE_MD_JAX_CACHE", os.path.join(os.path.dirname(os.path.dirname(__file__)), ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", CACHE)
# Programs that take a second or more are stored (0.25 s made the first session slower on CI, 341 -> 403 s: the
# cache's writes and reads of many small programs cost more than their compilation).
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def pytest_collection_modifyitems(config, items):
    """For pytest-xdist's ``--dist loadgroup`` (make test): the tests of a file that defines a module-scoped fixture
    stay together on one worker, so the fixture is built once; every other test is sent to a worker on its own,
    which keeps the workers busy to the end (a long file such as test_ablations.py no longer runs on one worker
    while the others wait).  Without xdist the mark does nothing."""
    import pytest

    for item in items:
        module_id = item.nodeid.split("::")[0]
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        if any(d.scope in ("module", "package", "session") and d.baseid == module_id
               for defs in info.name2fixturedefs.values() for d in defs):
            item.add_marker(pytest.mark.xdist_group(module_id))
