"""Whole files or none: a temporary file in the target's folder, fsynced, renamed over it."""

from __future__ import annotations

import contextlib
import os
import tempfile


@contextlib.contextmanager
def atomic_output(path, suffix: str = ""):
    """Yield a temporary name in ``path``'s folder; on success fsync it and rename it over ``path``.

    A reader never sees a partial file, and a failed write (any exception, KeyboardInterrupt included) leaves
    neither a temporary file nor a changed ``path``.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-" + os.path.basename(path) + "-", suffix=suffix, dir=folder)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
