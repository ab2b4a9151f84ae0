"""Durable byte writes for the atomic writers (FCLIB files, checkpoints).

The writers build their HDF5 file in memory (h5py's core driver, no backing store)
and hand the bytes to :func:`write_bytes_durably`, then rename the temporary file
into place. A failing write (no space left on the device, file too large) is then a
plain ``OSError`` raised here; letting HDF5 write the file itself, its failure to
flush on close left h5py's objects in a state that crashed the interpreter
(measured under RLIMIT_FSIZE, tests/test_faults.py).
"""
from __future__ import annotations

import os

__all__ = ["write_bytes_durably"]


def write_bytes_durably(path, data: bytes) -> None:
    """Write ``data`` to ``path`` (created or truncated), then fsync it.

    Raises
    ------
    OSError
        Any failure of the write (ENOSPC, EFBIG, EIO, ...) or of the fsync.
    """
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    try:
        view = memoryview(data)
        while view:
            k = os.write(fd, view)
            view = view[k:]
        os.fsync(fd)
    finally:
        os.close(fd)
