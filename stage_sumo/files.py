"""Writing files so that no reader (and no crash) ever sees half of one: the package's one atomic-write helper.

The temporary file is a hidden sibling `.NAME.tmp-PID` created by the writer itself, not by
`tempfile.mkstemp`: mkstemp creates mode 0600, which would survive the rename and leave
checkpoints, reports and cached networks unreadable to the group where the umask says otherwise.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable

TEMP_MARK = ".tmp-"
"""Every temporary file's name contains this, so a resumed run can recognise (and remove) stale ones."""


def temporary_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}{TEMP_MARK}{os.getpid()}")


def atomic_write(path: str | Path, writer: Callable[[Path], None]) -> None:
    """Call `writer(temp_path)`, then move the temp file onto `path`; no partial file survives an error."""
    path = Path(path)
    tmp = temporary_sibling(path)
    try:
        writer(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_json_atomic(path: str | Path, payload: dict) -> None:
    """JSON (indented, strict: no NaN) through `atomic_write`; the parent directory is created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(payload, indent=2, allow_nan=False) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
