"""Command line: ``jaxident reproduce``, ``tune``, ``alpha``, ``study`` and ``replay``.

One module per subcommand (`reproduce`, `tune`, `alpha`, `study` with
``replay``), each with
``add_parser(subparsers)`` and ``run(args)``; `options` holds what they share,
including the checks of every file a user names. Errors a user can fix (bad
values, missing or malformed files) print one line and exit with code 2.
The command selects matplotlib's Agg backend; the library never does.

Benchmarks run as ``python -m benchmarks.NAME`` from a checkout.
"""

from __future__ import annotations

import argparse
import sys

from jaxident.cli import alpha, reproduce, study, tune


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit code 2."""

    def error(self, message):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The ``jaxident`` parser with every subcommand."""
    p = _Parser(prog="jaxident", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in (reproduce, tune, alpha, study):
        module.add_parser(sub)
    return p


def main(argv=None) -> int:
    """Parse ``argv`` (default: ``sys.argv[1:]``) and run the subcommand; the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")  # figures go to files; no display needed
    try:
        return args.run(args)
    except ValueError as e:  # options.UsageError and the library's input checks
        sys.stderr.write(f"jaxident {args.command}: error: {e}\n")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
