"""The ``armor-mav`` command line: sub-commands live in ``armor_mav.commands``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from armor_mav import __version__, commands


class UserError(Exception):
    """A problem with what the user gave us: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="armor-mav", description="ARMOR attack-resilient UAV control over MAVLink")
    ap.add_argument("--version", action="version", version=f"armor-mav {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for m in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        importlib.import_module(f"armor_mav.commands.{m.name}").register(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (UserError, ValueError, FileNotFoundError, OSError) as e:
        print(f"armor-mav: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
