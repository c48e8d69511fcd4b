"""Import pybullet without its build banner (printed on stderr at import time, from C)."""

import os

_saved = os.dup(2)
try:
    with open(os.devnull, "w") as _null:
        os.dup2(_null.fileno(), 2)
        import pybullet
finally:
    os.dup2(_saved, 2)
    os.close(_saved)

__all__ = ["pybullet"]
