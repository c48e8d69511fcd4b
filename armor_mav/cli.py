"""The ``armor-mav`` command line: sub-commands live in ``armor_mav.commands``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import re
import sys

from armor_mav import __version__, commands

# A value argparse would take for an option because it starts with '-': a list of numbers, e.g. -5,3,-4.
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_DASH_NUMBERS = re.compile(rf"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?:,{_NUMBER})*$")


class UserError(Exception):
    """A problem with what the user gave us: printed as one line, exit status 2."""


# A package a sub-command needs that the core install (pip install armor-mav) leaves out -> what it is, the extra.
EXTRAS = {"pybullet": ("the simulator", "sim"), "gymnasium": ("the simulator", "sim"), "tqdm": ("the simulator", "sim"),
          "torch": ("torch", "train"), "stable_baselines3": ("the training tools", "train"),
          "matplotlib": ("matplotlib", "plot"), "pyulog": ("pyulog", "logs")}
COMMAND_EXTRAS = {"train": ("the training tools", "train")}  # whichever of its packages is missing


def missing_extra(command: str, error: ModuleNotFoundError) -> str | None:
    """The one-line hint for a sub-command that imported a package of an extra that is not installed, or None."""
    root = (error.name or "").partition(".")[0]
    if root not in EXTRAS:
        return None
    what, extra = COMMAND_EXTRAS.get(command, EXTRAS[root])
    return f"armor-mav {command} needs {what}: pip install 'armor-mav[{extra}]'"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="armor-mav", description="ARMOR attack-resilient UAV control over MAVLink")
    ap.add_argument("--version", action="version", version=f"armor-mav {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for m in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        importlib.import_module(f"armor_mav.commands.{m.name}").register(sub)
    return ap


def _value_options(parser: argparse.ArgumentParser) -> dict[str, set[str]]:
    """Per sub-command, its options that take exactly one value."""
    out: dict[str, set[str]] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sp in action.choices.items():
                out[name] = {s for a in sp._actions if a.option_strings and a.nargs is None for s in a.option_strings}
    return out


def join_dash_values(argv: list[str], value_options: dict[str, set[str]]) -> list[str]:
    """``--goal -5,3,-4`` -> ``--goal=-5,3,-4``: argparse takes a value that starts with '-' (and is not a
    single number) for an option and refuses it, so a negative first component needs the ``=`` form."""
    out: list[str] = []
    opts: set[str] = set()
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            out += argv[i:]
            break
        if not opts and tok in value_options:
            opts = value_options[tok]
        if tok in opts and i + 1 < len(argv) and _DASH_NUMBERS.match(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def parse_args(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> argparse.Namespace:
    """Parse the command line as users type it (see :func:`join_dash_values`)."""
    parser = parser or build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    return parser.parse_args(join_dash_values(argv, _value_options(parser)))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse_args(argv, parser)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ModuleNotFoundError as e:
        hint = missing_extra(args.command, e)
        if hint is None:
            raise
        print(f"armor-mav: error: {hint}", file=sys.stderr)
        return 2
    except (UserError, ValueError, FileNotFoundError, OSError) as e:
        print(f"armor-mav: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    # run as ``python -m armor_mav.cli``: use the importable module, so the UserError that sub-commands raise
    # (``from armor_mav.cli import UserError``) is the class main() catches, not a second copy in __main__
    from armor_mav.cli import main as _main

    sys.exit(_main())
