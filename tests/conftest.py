"""Test configuration: the JAX CPU backend in float64 (validation tolerances are tight).

The float32 default of the package is exercised through the CLI tests, which run without --x64.
A persistent compilation cache in the repository (.jax_cache, git-ignored) saves recompiling the same
programs across test processes; SPHERE_MD_JAX_CACHE names another folder (an empty one measures a cold run,
as on CI's fresh clone).
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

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
