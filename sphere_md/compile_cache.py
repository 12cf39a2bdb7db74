"""JAX's persistent compilation cache, on by default for the library and the CLI (issue 21, item 2).

A run's programs (the run loop, the observers, the list builds) take seconds to compile and are the same from one
process to the next; with the cache a second ``sphere-md run`` of the same shapes loads them from disk instead.

    folder     $SPHERE_MD_CACHE_DIR, else $XDG_CACHE_HOME/sphere_md/jax, else ~/.cache/sphere_md/jax
    off        SPHERE_MD_CACHE_DIR=off (or none, 0, or empty), or ``sphere-md --no-cache COMMAND``
    yours      a cache folder you already gave JAX (JAX_COMPILATION_CACHE_DIR, or jax.config's
               jax_compilation_cache_dir set before sphere_md is imported) is kept as it is

Every program is stored, however fast it compiled (jax_persistent_cache_min_compile_time_secs = 0 unless
JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS says otherwise), so a warm run compiles nothing.
The cache is keyed by the program, the jax/jaxlib versions and the machine, so a stale entry is never used.

Known risk: jaxlib 0.10.1 has crashed (segfault) inside LoadedExecutable.serialize(), the cache write, in pytest
processes that had compiled many hundreds of programs (~150 tests, 2026-12-14; tests/conftest.py, .ci/run).  A
CLI command compiles a handful; the mechanism grid runs each part in its own process.  No crash was seen in a
single command; if one is, SPHERE_MD_CACHE_DIR=off turns the cache off.
"""

from __future__ import annotations

import os

OFF = ("off", "none", "0", "")
ENVIRONMENT = "SPHERE_MD_CACHE_DIR"


def default_folder(environ=None) -> str:
    """$XDG_CACHE_HOME/sphere_md/jax, or ~/.cache/sphere_md/jax."""
    environ = os.environ if environ is None else environ
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "sphere_md", "jax")


def chosen_folder(environ=None) -> str | None:
    """The cache folder the environment asks for (None: off)."""
    environ = os.environ if environ is None else environ
    if ENVIRONMENT in environ:
        value = environ[ENVIRONMENT].strip()
        return None if value.lower() in OFF else os.path.expanduser(value)
    return default_folder(environ)


def enable(folder: str | None = None, *, force: bool = False) -> str | None:
    """Point JAX's persistent compilation cache at ``folder`` (default :func:`chosen_folder`); returns the folder
    in use, or None when off.  Leaves a folder already configured for JAX alone unless ``force``."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current and not force:
        return current
    folder = chosen_folder() if folder is None else folder
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None            # an unwritable cache folder must never stop a run: compile instead
    jax.config.update("jax_compilation_cache_dir", folder)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        # every program, the small eager ones of placement and file writing too (~35 at 0.02-0.08 s each for a
        # default run): a warm run then compiles nothing
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder


def disable() -> None:
    """No persistent cache for the rest of this process (``sphere-md --no-cache``)."""
    import jax

    jax.config.update("jax_compilation_cache_dir", None)
