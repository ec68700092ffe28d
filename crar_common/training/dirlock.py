"""One writer per run directory: an advisory `flock` on `<dir>/.lock`, released when the holder
exits (also on kill -9), so two trainers never append to the same logs or checkpoints."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path


class DirLockedError(RuntimeError):
    pass


class DirLock:
    def __init__(self, directory: str | Path, what: str = "process"):
        self.path = Path(directory) / ".lock"
        self.what = what
        self._fh = None

    def acquire(self) -> DirLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = self.path.open("a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "?"
            fh.close()
            raise DirLockedError(f"{self.path.parent} is in use by another {self.what} (pid {holder}); "
                                 "stop it or choose another directory") from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        self._fh = fh
        return self

    def release(self) -> None:
        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None

    def __enter__(self) -> DirLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
