"""The ``vhr`` command.

Each command group lives next to the code it drives and registers itself with
``register(subparsers)``; every leaf sets ``func(args) -> int``. Bad input
(:class:`vhr.errors.InputError`, argparse errors) prints one line and exits with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from vhr import __version__
from vhr.errors import BackendError, InputError

# (module, attribute) of each command group's register function, in --help order
GROUPS = (
    ("vhr.render.cli", "register"),      # olat, relight, validate, demo
    ("vhr.subject.cli", "register"),     # subject
    ("vhr.hardware.cli", "register"),    # dome
    ("vhr.relight.cli", "register"),     # relight video / evaluate (adds to 'relight')
    ("vhr.recon.cli", "register"),       # recon
    ("vhr.meso.cli", "register"),        # meso
)

log = logging.getLogger("vhr")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2) naming the command."""

    def error(self, message: str) -> None:  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message}\n")


def add_common(p: argparse.ArgumentParser) -> None:
    """Flags every leaf command takes."""
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars, warnings only")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def positive_int(name: str):
    """An argparse ``type=`` for integers >= 1; errors name the flag ``name``."""
    def conv(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {v}")
        return v
    return conv


def int_list(name: str):
    """An argparse ``type=`` for comma-separated integers -> tuple; errors name ``name``."""
    def conv(s):
        try:
            return tuple(int(x) for x in s.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be comma-separated integers, got {s!r}") from None
    return conv


def add_group(subparsers, groups: dict, name: str, help: str, description: str):
    """A command group ``vhr <name>``: its parser (description shown verbatim) and the
    required sub-command action, registered in ``groups`` so later modules can add leaves."""
    p = subparsers.add_parser(name, help=help, description=description,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest=f"{name}_command", metavar="<leaf>")
    sub.required = True
    groups[name] = sub
    return sub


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
    for mod, attr in GROUPS:
        try:
            module = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith(mod):
                continue  # that pipeline stage is not part of this build yet
            raise
        getattr(module, attr)(sub, parser._vhr_groups)
    return parser


def progress_enabled(args) -> bool:
    return not getattr(args, "quiet", False) and os.environ.get("VHR_NO_PROGRESS") != "1"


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


if __name__ == "__main__":
    sys.exit(main())
