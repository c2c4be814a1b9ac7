"""A local filesystem for pyarrow that counts the bytes actually read: proof of what a query touched."""

from __future__ import annotations

import os
import threading
from typing import Any

import pyarrow as pa
import pyarrow.fs as pafs


class _CountingFile:
    """A read-only binary file whose reads add to its handler's counters."""

    def __init__(self, path: str, handler: CountingHandler):
        self._f = open(path, "rb")  # noqa: SIM115 - closed by pyarrow through close()
        self._h = handler
        self.closed = False

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self._h.add(len(data))
        return data

    def readinto(self, buf: Any) -> int:
        k = self._f.readinto(buf)
        self._h.add(k or 0)
        return k or 0

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def size(self) -> int:
        return os.fstat(self._f.fileno()).st_size

    def close(self) -> None:
        self._f.close()
        self.closed = True

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def writable(self) -> bool:
        return False


class CountingHandler(pafs.FileSystemHandler):
    """Read-only local files through Python, counting bytes read and files opened."""

    def __init__(self) -> None:
        self._local = pafs.LocalFileSystem()
        self._lock = threading.Lock()
        self.bytes_read = 0
        self.files_opened: set[str] = set()

    def add(self, n: int) -> None:
        with self._lock:
            self.bytes_read += n

    def __eq__(self, other: object) -> bool:
        return self is other

    def __ne__(self, other: object) -> bool:
        return self is not other

    def get_type_name(self) -> str:
        return "ciskit-counting"

    def normalize_path(self, path: str) -> str:
        return path

    def get_file_info(self, paths: list[str]) -> list[pafs.FileInfo]:
        return self._local.get_file_info(paths)

    def get_file_info_selector(self, selector: pafs.FileSelector) -> list[pafs.FileInfo]:
        return self._local.get_file_info(selector)

    def open_input_file(self, path: str) -> pa.PythonFile:
        with self._lock:
            self.files_opened.add(path)
        return pa.PythonFile(_CountingFile(path, self), mode="r")

    def open_input_stream(self, path: str) -> pa.PythonFile:
        return self.open_input_file(path)

    def _read_only(self, *args: Any, **kwargs: Any) -> None:
        raise OSError("the counting filesystem is read-only")

    create_dir = delete_dir = delete_dir_contents = delete_root_dir_contents = _read_only
    delete_file = move = copy_file = open_output_stream = open_append_stream = _read_only


def counting_filesystem() -> tuple[pafs.PyFileSystem, CountingHandler]:
    """(filesystem, handler): pass the filesystem to pyarrow, read ``handler.bytes_read`` afterwards."""
    handler = CountingHandler()
    return pafs.PyFileSystem(handler), handler
