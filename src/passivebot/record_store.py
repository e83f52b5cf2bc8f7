"""Where a run keeps its recorded samples: in memory, or in files mapped from a directory.

A run knows how many samples it will record when it starts, so each recorded quantity is one
buffer allocated up front (:class:`passivebot.sim._Column`, and the compiled loop's columns).
An hour at 100 Hz is 360 000 samples of ~390 bytes for two robots: 140 MB, which a long run
holds resident to its end. With a ``record_dir`` the buffers are instead files in that
directory, mapped into the process (``mmap``, ``MAP_SHARED``), and every block of samples is
released from the process once written (``madvise(MADV_DONTNEED)``): the kernel keeps the
pages in its page cache and writes them to the file, the process's resident memory no longer
grows with the run, and a read of a released sample faults it back in, unchanged. The values
are those of the in-memory buffers, bit for bit (the same writes into a different buffer).

Each file is created, given its blocks up front (``posix_fallocate``, or zeros written where
there is none), so a full disk is an error at the start, never a ``SIGBUS`` at a write in
mid-run; then mapped, and unlinked at once: it lives exactly as long as the arrays that map
it and leaves nothing behind, even after a crash.

Written by hand: numpy's ``memmap`` neither reserves the file's blocks nor releases pages.
"""

from __future__ import annotations

import mmap
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import DTypeLike, NDArray

__all__ = ["RELEASE_ROWS", "RecordSpaceError", "RecordStore"]

_PAGE = mmap.PAGESIZE
#: A mapped column's written rows are released every this many (both loops).
RELEASE_ROWS = 1 << 12


class RecordSpaceError(OSError):
    """The record directory cannot hold a run's recording (raised before the run starts)."""


class RecordStore:
    """Allocates a run's record buffers: anonymous memory (``directory`` None) or mapped files.

    Parameters
    ----------
    directory : path or None
        An existing, writable directory for the buffers' files; None keeps them in memory.

    Raises
    ------
    ValueError
        If ``directory`` is not an existing, writable directory.
    """

    def __init__(self, directory: str | os.PathLike[str] | None = None) -> None:
        if directory is None:
            self.directory: Path | None = None
            return
        if not isinstance(directory, str | os.PathLike):
            raise TypeError(f"record_dir: must be a path, got {type(directory).__name__} {directory!r}")
        d = Path(directory)
        if not d.is_dir():
            raise ValueError(f"record_dir: {str(d)!r} is not an existing directory")
        if not os.access(d, os.W_OK | os.X_OK):
            raise ValueError(f"record_dir: {str(d)!r} is not writable")
        self.directory = d

    @property
    def mapped(self) -> bool:
        """Whether buffers are files mapped from :attr:`directory`."""
        return self.directory is not None

    def empty(self, shape: tuple[int, ...], dtype: DTypeLike = float) -> NDArray[Any]:
        """An uninitialised C-contiguous array (zeros, when mapped).

        Raises
        ------
        RecordSpaceError
            If the directory cannot hold the buffer (``record_dir: ... has no space for N bytes``).
        """
        dt = np.dtype(dtype)
        if self.directory is None:
            return np.empty(shape, dtype=dt)
        size = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
        if size == 0:
            return np.empty(shape, dtype=dt)
        fd, name = tempfile.mkstemp(prefix=".passivebot-record-", dir=self.directory)
        try:
            os.unlink(name)  # the mapping keeps the file; nothing is left once it is closed
            try:
                _reserve(fd, size)
            except OSError as exc:
                raise RecordSpaceError(exc.errno, f"record_dir: {str(self.directory)!r} has no space for {size} "
                                                  f"bytes ({exc.strerror})") from None
            buf = mmap.mmap(fd, size, flags=mmap.MAP_SHARED, prot=mmap.PROT_READ | mmap.PROT_WRITE)
        finally:
            os.close(fd)
        return np.frombuffer(buf, dtype=dt).reshape(shape)

    def release(self, array: NDArray[Any], rows: int) -> None:
        """Let the process drop the pages of ``array``'s first ``rows`` rows (mapped buffers only).

        They stay in the file (and the page cache); reading them again faults them back in,
        unchanged. Only whole pages are released: the one that holds row ``rows`` stays.
        """
        buf = _mapping(array)
        if buf is None or rows <= 0:
            return
        row_bytes = array.strides[0] if array.ndim else array.itemsize
        start = _offset(array, buf)
        stop = ((start + rows * row_bytes) // _PAGE) * _PAGE
        first = -(-start // _PAGE) * _PAGE
        if stop > first and hasattr(buf, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
            buf.madvise(mmap.MADV_DONTNEED, first, stop - first)

    def release_all(self, array: NDArray[Any]) -> None:
        """:meth:`release` every row of ``array``."""
        if array.ndim:
            self.release(array, array.shape[0])


def _reserve(fd: int, size: int) -> None:
    """Give the file ``size`` bytes of real blocks (zeros): a write to the mapping then never
    meets a full disk. ``posix_fallocate`` where the system has it (Linux), else zeros written."""
    if hasattr(os, "posix_fallocate"):
        os.posix_fallocate(fd, 0, size)
        return
    chunk = bytes(1 << 20)
    left = size
    while left > 0:
        left -= os.write(fd, chunk[: min(left, len(chunk))])


def _mapping(array: NDArray[Any]) -> mmap.mmap | None:
    """The ``mmap`` under ``array`` (through its views), or None."""
    base: Any = array
    while base is not None and not isinstance(base, mmap.mmap):
        base = getattr(base, "base", None) if isinstance(base, np.ndarray) else getattr(base, "obj", None)
    return base if isinstance(base, mmap.mmap) else None


def _offset(array: NDArray[Any], buf: mmap.mmap) -> int:
    """Byte offset of ``array``'s first element in ``buf``."""
    view = np.frombuffer(buf, dtype=np.uint8)
    return int(array.__array_interface__["data"][0] - view.__array_interface__["data"][0])
