"""What is at a path a file is read from or written into, and making the folder one goes in: saying why not."""
from __future__ import annotations

from pathlib import Path


def make_folder(d: Path) -> str | None:
    """Create folder `d` and its parents unless it exists: None when it is there, else why it cannot be."""
    try:                                  # (a name too long for the file system: even exists() raises)
        if d.exists() and not d.is_dir():
            return "it is a file, not a folder"
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return str(e.strerror or e)
    return None


def other_than_a_file(p: Path) -> str | None:
    """What is at `p` when it exists and is not a regular file ("a folder", "a device or a pipe": reading a pipe
    waits for a writer forever, writing over a device replaces it), else None."""
    try:
        if not p.exists() or p.is_file():
            return None
        return "a folder" if p.is_dir() else "a device or a pipe"
    except OSError:                       # (a name too long: whoever opens it next says so)
        return None


def is_file(p: Path) -> bool:
    """Path.is_file, but False (not an OSError) for a name too long for the file system."""
    try:
        return p.is_file()
    except OSError:
        return False
