"""Small file-system helpers shared by the writers."""
from __future__ import annotations

import os


def current_umask() -> int:
    """The process umask (reading it requires setting it; restored at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask
