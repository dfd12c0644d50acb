"""Writing files so that a reader never sees a half-written one."""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path

__all__ = ["atomic_write"]


def atomic_write(path: str | Path, data: str | bytes) -> None:
    """Replace ``path`` by ``data`` (text, written as UTF-8 with no newline translation, or bytes).

    The data go to a new temporary file in the same folder (created with the usual
    permissions, so the umask applies), are flushed and fsynced, and the temporary file is
    then renamed over ``path`` with :func:`os.replace`.  ``path`` therefore holds either
    its old content or all of ``data``, never part of it; on any failure the temporary file
    is removed and the exception propagates.  Missing parent folders are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    if isinstance(data, str):
        data = data.encode("utf-8")
    try:
        with open(tmp, "xb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
