"""Entry point of ``gsg``.

Subcommands are modules of this package named ``cmd_<name>.py``; each defines::

    HELP: str                                  # one line for `gsg --help`
    def add_arguments(p: argparse.ArgumentParser) -> None
    def run(args: argparse.Namespace) -> int   # exit code

A command with sub-commands (``gsg bench render``) is a module ``cmd_<group>_<name>.py`` with the
same three names; the group parser is made here. A module may set ``DESCRIPTION`` (the text of its
own ``--help``, with an example).

Exit codes: 0 ok, 2 usage or config error, 1 runtime failure with a one-line cause (the full
traceback only with -v).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
import traceback

from gsg_core import __version__
from gsg_core.errors import ConfigError, GsgError
from gsg_core.logs import setup_logging

GROUPS = {
    "bench": "speed and quality benchmarks (JSON output)",
    "eval": "evaluate a map against ground truth",
    "export": "export parts of a map to other formats",
    "sources": "inspect frame sources",
}
"""Commands made of sub-commands; their modules are cmd_<group>_<name>.py."""


def _commands() -> dict[str, object]:
    import gsg_core.cli as pkg

    mods = {}
    for info in pkgutil.iter_modules(pkg.__path__):
        if info.name.startswith("cmd_"):
            mods[info.name[4:]] = importlib.import_module(f"gsg_core.cli.{info.name}")
    return mods


def _add_verbosity(p: argparse.ArgumentParser, default: object) -> None:
    verb = p.add_mutually_exclusive_group()
    verb.add_argument("-q", "--quiet", action="store_true", default=default,
                      help="only warnings and errors")  # fmt: skip
    verb.add_argument("-v", "--verbose", action="store_true", default=default,
                      help="debug logs, full tracebacks")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gsg",
        description="Dynamic 3D Gaussian scene graphs from posed RGB-D streams.",
        epilog="Example: gsg run --out maps/demo   (maps the built-in synthetic scene)",
    )
    parser.add_argument("--version", action="version", version=f"gsg {__version__}")
    _add_verbosity(parser, default=False)
    # -q/-v are accepted after the subcommand too (`gsg run -q`); SUPPRESS keeps the top-level value
    common = argparse.ArgumentParser(add_help=False)
    _add_verbosity(common, default=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction] = {}
    commands = _commands()
    for name in sorted(commands):
        mod = commands[name]
        group = next((g for g in GROUPS if name.startswith(g + "_")), None)
        if group is not None:
            if group not in groups:
                gp = sub.add_parser(
                    group, help=GROUPS[group], description=GROUPS[group], parents=[common]
                )
                groups[group] = gp.add_subparsers(
                    dest="subcommand", metavar="SUBCOMMAND", required=True
                )
            target, sub_name = groups[group], name[len(group) + 1 :]
        else:
            target, sub_name = sub, name
        p = target.add_parser(
            sub_name,
            help=mod.HELP,
            description=getattr(mod, "DESCRIPTION", mod.HELP),
            formatter_class=argparse.RawDescriptionHelpFormatter,
            parents=[common],
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(-1 if args.quiet else (1 if args.verbose else 0))
    if not getattr(args, "_run", None):
        parser.print_help(sys.stderr)
        return 2
    log = logging.getLogger("gsg")
    try:
        return int(args._run(args) or 0)
    except ConfigError as exc:
        if args.verbose:
            traceback.print_exc()
        print(f"gsg: config error: {exc}", file=sys.stderr)
        return 2
    except GsgError as exc:
        if args.verbose:
            traceback.print_exc()
        print(f"gsg: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("gsg: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line unless -v, but say it is unexpected
        if args.verbose:
            traceback.print_exc()
        else:
            log.debug("unexpected error", exc_info=True)
        print(
            f"gsg: unexpected error: {type(exc).__name__}: {exc} (run with -v for the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
