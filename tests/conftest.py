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
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
