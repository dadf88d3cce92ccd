"""pybullet, imported without the build-time banner its C code prints on stdout.

The banner would otherwise corrupt anything a command writes to stdout, such as JSON.
"""

from __future__ import annotations

import os
import sys


def _import_quietly():
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        import pybullet
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
    return pybullet


pybullet = _import_quietly()
