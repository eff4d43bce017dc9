"""Atomic file output: write to a temporary name in the target folder, then rename.

An interrupted run (an exception, Ctrl-C) leaves no partial file behind, and an
existing output is replaced only when ``overwrite`` is true.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from ..errors import InputError


def refuse_existing(path: str | os.PathLike, overwrite: bool) -> Path:
    """The one overwrite refusal: an existing ``path`` is replaced only with ``overwrite``.

    Also refuses a path below a regular file (``out.png/mesh.ply``), which no folder can be made for.
    """
    path = Path(path)
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{path}: {parent} is a file, not a folder; choose another output path")
            break
    if path.exists() and not overwrite:
        raise InputError(f"{path} exists; pass --overwrite (overwrite=True) to replace it")
    return path


def check_writable(path: str | os.PathLike, overwrite: bool = True) -> Path:
    """Refuse to replace an existing ``path`` unless ``overwrite``; return it as a Path."""
    path = refuse_existing(path, overwrite)
    if path.is_dir():
        raise InputError(f"{path} is a folder; give a file name")
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def public_mode(path: Path, directory: bool = False) -> None:
    """Give a temporary file (0600) or folder (0700) the permissions a plain ``open`` would (umask)."""
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` when the block succeeds.

    The temporary name keeps the extension, so libraries that choose the format
    from it (trimesh, Pillow) still work.
    """
    path = check_writable(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".part{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        public_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_paths(paths: Sequence[str | os.PathLike]) -> Iterator[list[Path]]:
    """Temporary names for several outputs, all renamed into place when the block succeeds.

    For commands that write several files (a disparity, its colour map, depth, points, run.json):
    nothing appears until everything is written, and a failure or Ctrl-C removes every temporary
    file. The renames run in reverse order, so the first path (the main output) appears last: when
    it exists, its companions do too. Check the paths (:func:`check_writable`) before computing;
    this context replaces what is there.
    """
    finals = [Path(p) for p in paths]
    if len({f.resolve() for f in finals}) < len(finals):
        raise InputError(f"two outputs of this command have the same name ({', '.join(map(str, finals))})")
    tmps: list[Path] = []
    try:
        for f in finals:
            f.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{f.stem}.", suffix=f".part{f.suffix}", dir=f.parent)
            os.close(fd)
            tmps.append(Path(tmp))
        yield list(tmps)
        for tmp, f in reversed(list(zip(tmps, finals, strict=True))):
            public_mode(tmp)
            os.replace(tmp, f)
    except BaseException:
        for tmp in tmps:
            with contextlib.suppress(OSError):
                tmp.unlink()
        raise


def write_bytes(path: str | os.PathLike, data: bytes, overwrite: bool = True) -> Path:
    """Atomically write ``data`` to ``path``."""
    with atomic_path(path, overwrite) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str, overwrite: bool = True) -> Path:
    """Atomically write ``text`` (UTF-8) to ``path``."""
    return write_bytes(path, text.encode("utf-8"), overwrite)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; swap it in for ``path`` when the block succeeds.

    The folder is built under a hidden ``.<name>.XXXX.part`` name and removed when the
    block raises (an error, Ctrl-C), so a half-written output folder never appears.
    """
    import shutil

    out = refuse_existing(path, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    try:
        yield tmp
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def replace_dir(tmp: Path, out: Path) -> None:
    """Move a finished temporary folder to ``out`` (usual permissions), replacing what was there."""
    import shutil

    public_mode(tmp, directory=True)
    if out.exists():
        old = out.with_name(f".{out.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
