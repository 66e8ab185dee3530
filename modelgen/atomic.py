"""Publish a folder completely or not at all, replacing an old copy in one step.

`atomic_dir(target, fill)` runs fill(tmp) in a hidden sibling `.<name>.tmp-*` of `target` and
then puts it in place. An existing `target` is swapped with the new folder by one
`renameat2(RENAME_EXCHANGE)` (Linux, through ctypes), so a reader always finds either the old
or the new complete folder, also when the writer is killed at any point. Where the exchange is
unavailable (other systems, some network file systems) the old folder is renamed aside first and
put back by the next run if the writer died in between (the target is then briefly absent).

Writers into one parent folder take an exclusive `flock` on it around the short steps that
create, publish and clean up (concurrent builds of one spec both succeed, one after the other);
each writer also holds a lock on its own temporary folder while it fills it, so leftovers of
killed writers (unlocked `.<name>.tmp-*` / `.<name>.old-*`) are recognised and removed.
"""
from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import re
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

_UMASK = os.umask(0o022)
os.umask(_UMASK)
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


class OutputError(Exception):
    """The output location cannot be used (bad input: the CLIs exit 2)."""

    def __init__(self, path, what):
        self.path, self.what = str(path), what
        super().__init__(f"{path}: {what}")


def _renameat2():
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):   # glibc < 2.28, musl
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _renameat2()


def exchange(a, b) -> bool:
    """Swap the paths a and b atomically; False where the system or file system cannot."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


@contextmanager
def _locked(folder):
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _remove(path):
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            os.unlink(path)
        except OSError:
            pass


def _leftovers(parent: Path, name: str):
    """Temporaries of this module, and of its earlier version (`.<name>.<8 random>` and
    `.<name>.old.<8 random>` from tempfile.mkdtemp)."""
    pattern = re.compile(rf"\.{re.escape(name)}\.(tmp-|old-|old\.[a-z0-9_]{{8}}$|[a-z0-9_]{{8}}$)")
    return sorted(e.path for e in os.scandir(parent) if pattern.match(e.name))


def _clean(parent: Path, name: str, target: Path):
    """Under the parent's lock: restore a target a killed fallback writer left aside, then
    remove every leftover no live writer holds locked."""
    if not os.path.lexists(target):
        olds = [p for p in _leftovers(parent, name) if Path(p).name.startswith(f".{name}.old-")]
        if olds:
            os.rename(olds[-1], target)
    for path in _leftovers(parent, name):
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)
        except OSError:
            _remove(path)   # a symlink or a file swapped out by --force
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            continue        # a live writer's folder
        finally:
            os.close(fd)
        _remove(path)


def _check_target(target: Path, owned, force: bool, what: str):
    if force or not os.path.lexists(target):
        return
    if target.is_symlink() or not target.is_dir():
        raise OutputError(target, f"exists and is not a folder; use --force to replace it")
    if not any(target.iterdir()):
        return
    if owned is None or not owned(target):
        raise OutputError(target, f"exists and is {what}; use --force to replace it")


def _prepare_parent(parent: Path):
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(parent, "is not a folder") from None
    except NotADirectoryError:
        raise OutputError(parent, "a component of the path is not a folder") from None
    except OSError as exc:
        raise OutputError(parent, f"cannot create the output folder: {exc.strerror}") from None
    if not parent.is_dir():
        raise OutputError(parent, "is not a folder")


def atomic_dir(target, fill, owned=None, force=False, what="not an output of this program"):
    """Run fill(tmpdir) and publish tmpdir as `target` (see the module docstring); on any
    error nothing is left behind and an existing `target` is untouched. An existing non-empty
    `target` is replaced only if owned(target) is true or with force (OutputError otherwise).
    Returns fill's value."""
    target = Path(target)
    parent, name = target.parent, target.name
    _prepare_parent(parent)
    try:
        with _locked(parent):
            _clean(parent, name, target)
            _check_target(target, owned, force, what)
            tmp = tempfile.mkdtemp(prefix=f".{name}.tmp-", dir=parent)
            os.chmod(tmp, 0o777 & ~_UMASK)   # mkdtemp's 0700 would stay on the published folder
            tmp_fd = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
            fcntl.flock(tmp_fd, fcntl.LOCK_EX)
    except OSError as exc:
        raise OutputError(parent, f"cannot write the output folder: {exc.strerror}") from None
    try:
        value = fill(Path(tmp))
        with _locked(parent):
            _check_target(target, owned, force, what)
            if not os.path.lexists(target):
                os.rename(tmp, target)
            elif not exchange(tmp, target):
                old = tempfile.mkdtemp(prefix=f".{name}.old-", dir=parent)
                os.rmdir(old)
                os.rename(target, old)   # a kill from here to the next line: _clean restores
                try:
                    os.rename(tmp, target)
                except OSError:
                    os.rename(old, target)
                    raise
                tmp = old
            _remove(tmp)                 # the previous content
        return value
    except BaseException as exc:
        _remove(tmp)
        if isinstance(exc, OSError) and exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS,
                                                      errno.ENOSPC, errno.EDQUOT):
            raise OutputError(target, f"cannot write the output folder: {exc.strerror}") \
                from None
        raise
    finally:
        os.close(tmp_fd)
