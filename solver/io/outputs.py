"""Outputs: checked before the work, written atomically.

A run that fails must change nothing that existed.  So every output path is
checked before the (possibly long) solve by :func:`check_output_path`: the
folder a file goes into exists, is a folder and takes a new file; a file is
not a folder and a folder is not a file.  Then every file is written to a
temporary file beside its target and renamed over it (``os.replace``, atomic
on one file system): a reader sees the old file or the new one, never half
of one.  Several files that belong together (the project tables, a COLMAP
model, the outputs of one solve) are staged in a :class:`Staging` and renamed
only once all of them are written; when anything fails on the way, the
temporary files are removed and the old files are left as they were.
"""
from __future__ import annotations

import os
import signal
import stat
import tempfile
import threading
from contextlib import contextmanager

from ..project import ProjectError

#: the suffix of the temporary files (``name.<random>.part``)
PART = ".part"


def _probe(folder: str, what: str) -> None:
    """Create and remove a file in ``folder``: the only test of 'can I write
    here' that also holds for read-only file systems and for root.  A folder
    whose permissions let nobody write (``r-x``) is refused too: root could
    write into it, but its owner marked it read-only (shared reference data)."""
    try:
        if not os.stat(folder).st_mode & 0o222:
            raise ProjectError(f"{what}: cannot write into {folder} (the folder is read-only: its permissions let "
                               "nobody write)")
    except OSError:
        pass
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".crp-probe-", suffix=PART)
    except OSError as e:
        raise ProjectError(f"{what}: cannot write into {folder} ({e.strerror})") from None
    os.close(fd)
    os.remove(tmp)


def check_output_path(path, *, folder: bool = False, what: str = "") -> str:
    """Check that ``path`` can be written as a file (or, with ``folder``, as a
    folder that may exist already); returns the absolute path.  Raises a
    ProjectError naming ``what`` (e.g. "--report") and the path otherwise.
    Nothing is created."""
    if path is None or os.fspath(path) == "":
        raise ProjectError(f"{what or 'output'}: no path given")
    given = os.fspath(path)
    label = f"{what} {given}" if what else given
    if not folder and given.endswith((os.sep, "/")):
        raise ProjectError(f"{label}: ends with a separator (a folder), but a file is wanted here (give a file name)")
    path = os.path.realpath(given)  # through symbolic links: the file they point to is written
    label = f"{what} {path}" if what else path
    parent = os.path.dirname(path)
    if folder:
        if os.path.isdir(path):
            _probe(path, label)
            return path
        if os.path.exists(path):
            raise ProjectError(f"{label}: is a file, but a folder is wanted here")
    else:
        if os.path.isdir(path):
            raise ProjectError(f"{label}: is a folder, but a file is wanted here (give a file name)")
        if os.path.exists(path) and not os.path.isfile(path):
            raise ProjectError(f"{label}: is not a regular file")
    if not os.path.exists(parent):
        raise ProjectError(f"{label}: the folder {parent} does not exist")
    if not os.path.isdir(parent):
        raise ProjectError(f"{label}: {parent} is a file, not a folder")
    _probe(parent, label)
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise ProjectError(f"{label}: the file is read-only")
    return path


@contextmanager
def _uninterrupted():
    """Hold Ctrl+C (SIGINT) and SIGTERM back while the block runs, then deliver
    them: the renames of a commit happen all or none (main thread only; elsewhere
    signals do not arrive)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = []
    sigs = [s for s in (getattr(signal, "SIGINT", None), getattr(signal, "SIGTERM", None)) if s is not None]
    old = {s: signal.signal(s, lambda num, frame: held.append(num)) for s in sigs}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for num in held[:1]:
            signal.raise_signal(num)


def _mode_of(target: str) -> int:
    """The permission bits for a new version of ``target``: those of the file it
    replaces, else ``0o666`` less the process's umask."""
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


class Staging:
    """Files written to temporary names and renamed over their targets together.

    ::

        with Staging() as st:
            st.write_text(path_a, text)
            with st.open(path_b, "wb") as f:
                f.write(data)
        # both renamed here; on an exception neither is, and the temporaries are gone

    Folders a target needs are created (``makedirs``) at the first write;
    ``created`` lists them so that a failure removes the empty ones again.
    """

    def __init__(self):
        self._pending = []  # (temporary, target)
        self._remove = []  # targets removed at commit
        self._created = []

    def __enter__(self) -> "Staging":
        return self

    def __exit__(self, kind, value, tb) -> bool:
        if kind is None:
            self.commit()
        else:
            self.discard()
        return False

    def makedirs(self, folder: str) -> None:
        folder = os.path.abspath(folder)
        missing = []
        while not os.path.isdir(folder):
            missing.append(folder)
            folder = os.path.dirname(folder)
        for d in reversed(missing):
            os.mkdir(d)
            self._created.append(d)

    def path(self, target) -> str:
        """A new temporary file beside ``target`` (the file a symbolic link points
        to: the link stays); renamed over it at commit."""
        target = os.path.realpath(os.fspath(target))
        self.makedirs(os.path.dirname(target))
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(target), prefix="." + os.path.basename(target) + ".",
                                   suffix=PART)
        self._pending.append((tmp, target))
        try:  # the permissions a plain open() would give (mkstemp's are 0600): the old file's, else the umask's
            os.fchmod(fd, _mode_of(target))
        except OSError:
            pass
        finally:
            os.close(fd)
        return tmp

    def open(self, target, mode: str = "w", **kw):
        if "b" not in mode:
            kw.setdefault("encoding", "utf-8")
        return open(self.path(target), mode, **kw)

    def write_text(self, target, text: str, newline: str | None = None) -> None:
        with self.open(target, "w", newline=newline) as f:
            f.write(text)

    def write_bytes(self, target, data: bytes) -> None:
        with self.open(target, "wb") as f:
            f.write(data)

    def remove(self, target) -> None:
        """Remove ``target`` (if it exists) at commit, e.g. a table the new project has not."""
        self._remove.append(os.path.abspath(os.fspath(target)))

    def commit(self) -> None:
        """Rename every file into place (an interruption waits until all are)."""
        with _uninterrupted():
            for tmp, target in self._pending:
                os.replace(tmp, target)
            self._pending = []
            for target in self._remove:
                if os.path.isfile(target):
                    os.remove(target)
            self._remove = []

    def discard(self) -> None:
        for tmp, _ in self._pending:
            try:
                os.remove(tmp)
            except OSError:
                pass
        self._pending = []
        self._remove = []
        for d in reversed(self._created):
            try:
                os.rmdir(d)  # only if still empty
            except OSError:
                pass
        self._created = []


def atomic_write(path, data, *, newline: str | None = None) -> None:
    """Write text or bytes to ``path`` through a temporary file and a rename
    (a ProjectError naming the file when it cannot be written: nothing changed)."""
    with written(path):
        with Staging() as st:
            if isinstance(data, (bytes, bytearray, memoryview)):
                st.write_bytes(path, bytes(data))
            else:
                st.write_text(path, data, newline=newline)


@contextmanager
def written(what):
    """Turn an OSError of writing (a full disk, a file system gone read-only)
    into a ProjectError that names the file and says that nothing was changed
    (the Staging inside has removed its temporary files by then)."""
    try:
        yield
    except OSError as e:
        where = what if e.filename is None or os.path.basename(e.filename).endswith(PART) else e.filename
        raise ProjectError(f"{where}: cannot be written ({e.strerror}); no output was changed") from None


@contextmanager
def staged(staging: Staging | None = None):
    """The given staging (the caller commits it), or a new one committed at the end."""
    if staging is not None:
        yield staging
        return
    with Staging() as st:
        yield st
