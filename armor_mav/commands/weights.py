"""``armor-mav weights export``: write the numpy copy (.npz) beside weight files (.pt), for installs without torch."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("weights", help="weight files: export the numpy copies the daemon reads without torch")
    wsub = p.add_subparsers(dest="weights_command", metavar="ACTION", required=True)
    e = wsub.add_parser("export", help="write NAME.npz beside each NAME.pt and list it in NAME.json (needs torch)")
    e.add_argument("files", nargs="*", metavar="PT", help="weight files (default: every .pt the package ships)")
    e.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from armor_mav import weight_files

    files = [Path(f) for f in args.files] or sorted(weight_files.WEIGHTS_DIR.glob("*.pt"))
    for pt in files:
        if pt.suffix != ".pt":
            raise ValueError(f"{pt} is not a .pt weight file")
        out = weight_files.export_npz(pt)
        print(f"{out}  ({out.stat().st_size / 1e6:.2f} MB)")
    return 0
