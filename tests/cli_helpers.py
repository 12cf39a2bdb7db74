"""Calling the ``sphere-md`` command in-process, as its console script does (``sys.exit(main())``)."""

from __future__ import annotations

import contextlib
import io

from sphere_md.cli import main


def invoke(argv) -> tuple[int, str]:
    """(exit status, stderr) of ``sphere-md argv``; argparse's own SystemExit is caught like the shell would."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = exit_.code
    return code, err.getvalue()
