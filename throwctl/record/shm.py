"""Shared memory between the controller and its writer process: an anonymous file, inherited by descriptor, so
nothing is left behind when either side dies (the ring and the cycle journal both live in one)."""
from __future__ import annotations

import mmap
import os


def create(name: str, size: int) -> int:
    """The inheritable file descriptor of `size` zeroed bytes of shared memory."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create(name, 0)
    else:                                           # no memfd: an unlinked temporary file
        import tempfile
        fd, path = tempfile.mkstemp(prefix=name + "-")
        os.unlink(path)
    os.ftruncate(fd, size)
    os.set_inheritable(fd, True)
    return fd


def mapping(fd: int) -> tuple[mmap.mmap, int]:
    """The whole of `fd` mapped shared, and its size; with every page populated now: a first touch of a page
    later would be a page fault in the control loop."""
    size = os.fstat(fd).st_size
    return mmap.mmap(fd, size, flags=mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0)), size
