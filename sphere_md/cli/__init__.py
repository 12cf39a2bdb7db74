"""The ``sphere-md`` command (contract.md).  Each subcommand lives in its own module with ``add_parser``.

Errors in the input end the program with one line on stderr, ``sphere-md: error: <what is wrong>``, and
exit status 2; a run stopped by a guard exits 3, an interrupted run 130; nothing half-written is left.
"""

from __future__ import annotations

import argparse
import sys

from sphere_md import compile_cache
from sphere_md.initial import PlacementError
from sphere_md.io import FileFormatError
from sphere_md.validation import InputError


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (no usage dump), exit status 2."""

    def error(self, message):
        self.exit(2, f"sphere-md: error: {message} (see sphere-md {self.prog.split()[-1]} --help)\n")


SUBCOMMANDS = ("run", "sweep", "sensitivity", "reproduce", "info", "export")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = OneLineParser(prog="sphere-md", description=__doc__.splitlines()[0],
                           epilog="Run 'sphere-md COMMAND --help' for the options of each command.")
    parser.add_argument("--no-cache", action="store_true",
                        help="do not use JAX's persistent compilation cache (default: on, in $SPHERE_MD_CACHE_DIR "
                             "or ~/.cache/sphere_md/jax; SPHERE_MD_CACHE_DIR=off turns it off too)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(f"sphere_md.cli.{name}").add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.no_cache:
        compile_cache.disable()
    if getattr(args, "x64", False):
        import jax

        jax.config.update("jax_enable_x64", True)
    import warnings

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        print(f"sphere-md: warning: {message}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = one_line_warning
            return int(args.func(args) or 0)
    except (InputError, PlacementError, FileFormatError) as exc:
        print(f"sphere-md: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sphere-md: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
