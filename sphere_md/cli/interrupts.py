"""What ``sphere-md run`` and ``sphere-md sweep`` share at their chunk boundaries: the signals that stop a run after
its next checkpoint, and the progress bar."""

from __future__ import annotations

import signal
import sys


class Interrupt:
    """SIGINT/SIGTERM set a flag; the run stops at the next chunk boundary, after a checkpoint.

    A second signal raises KeyboardInterrupt at once (the file then keeps its last "running" checkpoint).
    """

    def __init__(self):
        self.signum = None

    def __enter__(self):
        self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _handle(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __exit__(self, *exc):
        for s, handler in self._old.items():
            signal.signal(s, handler)


class Stop(Exception):
    """Raised from a chunk callback after a signal: carries the partial result."""


def progress_bar(args, total: int, initial: int = 0, desc: str = "sphere-md run"):
    """A tqdm bar (elapsed, steps/s, ETA) on an interactive stderr or with --progress; None otherwise."""
    show = sys.stderr.isatty() if args.progress is None else args.progress
    if not show:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", unit_scale=True, desc=desc, file=sys.stderr,
                dynamic_ncols=True, smoothing=0.1)
