"""Small file-system helpers shared by the writers."""
from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path


def current_umask() -> int:
    """The process umask (reading it requires setting it; restored at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def replace_dir_atomically(staging: Path, final: Path) -> None:
    """Move a complete staging folder to ``final``; the old ``final`` is first moved beside
    ``staging`` (under a fresh name) and removed only after the move."""
    trash = None
    if final.exists():
        trash = staging.parent / f"old-{final.name}-{uuid.uuid4().hex[:8]}"
        os.replace(final, trash)
    os.replace(staging, final)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)
