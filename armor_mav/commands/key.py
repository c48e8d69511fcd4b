"""``armor-mav key new FILE``: make a MAVLink 2 signing key file for ``sitl`` / ``connect --signing-key``."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("key", help="MAVLink 2 signing keys (for sitl / connect --signing-key)",
                       description="Key file: one line of 64 hex characters (the 32-byte secret), '#' comment "
                                   "lines allowed, mode 0600. See docs/connect.md, 'Signing'.")
    keys = p.add_subparsers(dest="key_command", required=True)
    new = keys.add_parser("new", help="write a new random key to FILE (mode 0600; never overwrites)")
    new.add_argument("file", metavar="FILE")
    new.set_defaults(func=run_new)


def run_new(args: argparse.Namespace) -> int:
    from armor_mav.signing_key import write_key_file

    write_key_file(args.file)
    print(f"wrote a new signing key to {args.file} (mode 0600): give the same file to 'armor-mav sitl "
          f"--signing-key' and 'armor-mav connect --signing-key'")
    return 0
