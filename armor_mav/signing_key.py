"""MAVLink 2 signing key files: make one, read one.

The format (``armor-mav sitl`` and ``armor-mav connect`` both read keys here):
one line of 64 hexadecimal characters, the 32-byte secret; blank lines and lines starting with ``#``
are ignored; anything else is refused with a one-line error, and so is a file that its group or
others may read or write, and the all-zero key (SETUP_SIGNING's "off").
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

KEY_BYTES = 32
HEADER = "# armor-mav MAVLink 2 signing key: 32 bytes in hex. Keep it private (mode 0600).\n"


def parse_key(text: str, source: str = "key file") -> bytes:
    """The 32-byte secret in a key file's text; ValueError (one line, naming ``source``) otherwise."""
    lines = [ln.strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    if len(lines) != 1:
        raise ValueError(f"{source}: expected one line of {2 * KEY_BYTES} hex characters, found {len(lines)} lines")
    line = lines[0]
    if len(line) != 2 * KEY_BYTES or any(c not in "0123456789abcdefABCDEF" for c in line):
        raise ValueError(f"{source}: the key must be {2 * KEY_BYTES} hex characters ({KEY_BYTES} bytes)")
    key = bytes.fromhex(line)
    if not any(key):
        raise ValueError(f"{source}: the all-zero key means 'signing off' in MAVLink and cannot be used")
    return key


def read_key_file(path: str | os.PathLike) -> bytes:
    """The secret in the key file at ``path``; ValueError if it is missing, malformed or not private."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="ascii", errors="replace")
    except OSError as e:
        raise ValueError(f"cannot read signing key {p}: {e.strerror or e}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(f"signing key {p} is accessible by others (mode {stat.S_IMODE(mode):o}): chmod 600 {p}")
    return parse_key(text, f"signing key {p}")


def key_file_text(key: bytes) -> str:
    """What a key file holding ``key`` says."""
    if len(key) != KEY_BYTES or not any(key):
        raise ValueError(f"a signing key is {KEY_BYTES} bytes, not all zero")
    return HEADER + key.hex() + "\n"


def write_key_file(path: str | os.PathLike, key: bytes | None = None) -> bytes:
    """Write a new key file (mode 0600, never over an existing file); the key (random unless given)."""
    key = secrets.token_bytes(KEY_BYTES) if key is None else key
    text = key_file_text(key)
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ValueError(f"{p} exists; not overwriting a key (delete it first)") from None
    except OSError as e:
        raise ValueError(f"cannot create {p}: {e.strerror or e}") from None
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(p, 0o600)  # whatever the umask
    return key
