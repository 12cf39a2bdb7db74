"""What the benchmarks share: the environment of the sphere_md processes they time, and their json files."""

from __future__ import annotations

import json
import os
import subprocess


def child_env(path_first: str | None = None, **extra) -> dict:
    """os.environ for a timed sphere_md process: JAX on the CPU, ``extra`` set, ``path_first`` (a source tree) at
    the head of PYTHONPATH, and PYTHONDONTWRITEBYTECODE removed as the Makefile removes it (this VM sets it, and
    every process would then compile the ~1 900 modules it imports again, which a user's Python does not)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", **extra)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if path_first is not None:
        env["PYTHONPATH"] = os.pathsep.join([path_first] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep)
                                                            if p])
    return env


def write_json(path: str, result: dict) -> None:
    """``result`` as json at ``path``, whole or not at all (a temp file, then a rename)."""
    tmp = path + ".tmp"
    with open(tmp, "w") as handle:
        json.dump(result, handle, indent=1)
    os.replace(tmp, path)


def commit_of(tree: str) -> str:
    """The short commit of a source tree (its folder name when it is not a git checkout): an A/B side's name."""
    done = subprocess.run(["git", "-C", tree, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or os.path.basename(tree)
