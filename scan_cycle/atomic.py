"""Outputs written whole or not at all: each file goes to a temporary file in the same folder
and is renamed over the target only once it is complete (a crash or Ctrl-C leaves the old
file, never half a new one). The file gets the mode a plain ``open`` would give it (the
target's own mode when it exists, else 0o666 less the umask). A symbolic link is followed
(its target is replaced, the link stays); a target that is not a regular file (a pipe, a
terminal, /dev/stdout) is written directly, as there is nothing to rename over."""

import contextlib
import os
import stat
import tempfile
from pathlib import Path


class OutputPathError(ValueError):
    """An output path cannot be written; the message is one line for the user."""


def check_output_path(path: str | Path, directory: bool = False,
                      option: str | None = None) -> Path:
    """Raise OutputPathError unless ``path`` can be written (a file, or with ``directory`` a
    folder that exists or can be made): checked before a run so that nothing is lost after.
    ``option`` (e.g. ``"--json"``) starts the message."""
    p = Path(path)
    name = f"{option} {p}" if option else str(p)
    if not str(path):
        raise OutputPathError(f"{option or 'output'}: the path is empty")
    if directory:
        if p.exists() and not p.is_dir():
            raise OutputPathError(f"{name}: exists and is not a folder")
        parent = p if p.exists() else _existing_parent(p, name)
    else:
        if p.is_dir():
            raise OutputPathError(f"{name}: is a folder, not a file")
        parent = p.parent if str(p.parent) else Path(".")
        if not parent.is_dir():
            raise OutputPathError(f"{name}: the folder does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"{name}: the folder {parent} is not writable")
    if not directory and not _direct(p):
        try:  # what the write will do (os.access does not know /proc, read-only mounts, ...)
            fd, tmp = tempfile.mkstemp(prefix=".check.", dir=_real(p).parent)
        except OSError as exc:
            raise OutputPathError(f"{name}: cannot create a file in {_real(p).parent} "
                                  f"({exc.strerror})") from None
        os.close(fd)
        os.unlink(tmp)
    return p


def check_distinct_outputs(paths: dict) -> None:
    """OutputPathError when two of the options' paths ({option: path or None}) name the same
    file: the second would overwrite the first."""
    seen = {}
    for option, path in paths.items():
        if path:
            real = os.path.realpath(path)
            if real in seen:
                raise OutputPathError(f"{seen[real]} and {option} name the same file {path}")
            seen[real] = option


def _real(p: Path) -> Path:
    """The file a write to ``p`` lands in: the target of a symbolic link."""
    return p.resolve() if p.is_symlink() else p


def _direct(p: Path) -> bool:
    """Whether ``p`` exists and is not a regular file (written in place, not renamed over)."""
    try:
        return not stat.S_ISREG(os.stat(p).st_mode)
    except OSError:
        return False


def _existing_parent(p: Path, name: str) -> Path:
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputPathError(f"{name}: {parent} is not a folder")
            return parent
    return Path("/")


def _new_file_mode(target: Path) -> int:
    """The target's permission bits if it exists, else 0o666 less the process umask."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str | Path, keep_partial: bool = False):
    """Yield a temporary path beside ``path`` with the same suffix (writers that pick the
    format by suffix still work); it replaces ``path`` when the block ends without an
    exception, and is removed otherwise. With ``keep_partial`` it replaces ``path`` in both
    cases: for a stream whose every record is whole once written (a sweep's rows)."""
    if _direct(Path(path)):
        yield Path(path)
        return
    target = _real(Path(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}",
                               dir=target.parent if str(target.parent) else ".")
    os.close(fd)
    try:
        os.chmod(tmp, _new_file_mode(target))
    except BaseException:
        os.unlink(tmp)
        raise
    try:
        yield Path(tmp)
    except BaseException:
        if keep_partial:
            os.replace(tmp, target)
        else:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        raise
    try:
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", keep_partial: bool = False, **kwargs):
    """``open`` on a temporary file beside ``path``, renamed over it when the block ends
    without an exception (with ``keep_partial`` also when it raises, see atomic_path)."""
    with atomic_path(path, keep_partial) as tmp, open(tmp, mode, **kwargs) as f:
        yield f
        f.flush()
        if stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # (a pipe or terminal has no fsync)
            os.fsync(f.fileno())
