"""Small file-system helpers shared by the writers."""
from __future__ import annotations

import os
import shutil
import tempfile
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


def write_bytes_atomically(path: Path, data: bytes) -> None:
    """``data`` to ``path`` through a temp file in the same folder, fsync'd, then os.replace: ``path``
    is the previous complete file or the new one; no temp file is left on failure. A new file is
    0644 (an existing one keeps its mode)."""
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp_name, path.stat().st_mode & 0o777 if path.exists() else 0o644)  # mkstemp made it 0600
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
