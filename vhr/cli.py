"""The ``vhr`` command.

Each command group is a module of the application layer :mod:`vhr.commands` with
``register(subparsers, groups)``; every leaf sets ``func(args) -> int``. Bad input
(:class:`vhr.errors.InputError`, argparse errors) prints one line and exits with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from vhr import __version__
from vhr.commands import GROUPS
from vhr.errors import BackendError, InputError

log = logging.getLogger("vhr")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2) naming the command, and no abbreviated
    long options: ``--work`` is not taken for ``--workers``, and a script's flags keep their
    meaning when a command gains a flag with the same prefix."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="vhr", description=(
        "vhr: a simulated light stage, a digital human with exact ground truth, and the "
        "reconstruction, mesoscopic-detail and relighting pipelines of Huynh (USC 2021)."),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'vhr <command> --help' for a command's options. VHR_VARIANT picks the Mitsuba variant.")
    parser.add_argument("--version", action="version", version=f"vhr {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="<command>", parser_class=_Parser)
    sub.required = True
    parser._vhr_groups = {}  # name -> subparsers action of that group, for groups that extend others
    for name in GROUPS:  # a group that fails to import is an error, never a silently missing command
        importlib.import_module(f"vhr.commands.{name}").register(sub, parser._vhr_groups)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if getattr(args, "verbose", False) else (
        logging.WARNING if getattr(args, "quiet", False) else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if getattr(args, "quiet", False):
        os.environ["VHR_NO_PROGRESS"] = "1"
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"vhr {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BackendError as exc:
        print(f"vhr {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("vhr: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `vhr stage list | head`: the reader left; exit quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
