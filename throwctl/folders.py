"""Making the folder a file is written into, and saying why not."""
from __future__ import annotations

from pathlib import Path


def make_folder(d: Path) -> str | None:
    """Create folder `d` and its parents unless it exists: None when it is there, else why it cannot be."""
    if d.exists() and not d.is_dir():
        return "it is a file, not a folder"
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return str(e.strerror or e)
    return None
