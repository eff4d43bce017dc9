"""Resolving file names found inside dataset manifests, safely."""

from __future__ import annotations

from pathlib import Path

from ..errors import DatasetError
from .images import IMAGE_EXTENSIONS_READ


def inside(root: Path, rel: str, where: str) -> Path:
    """``root / rel``, refusing names that leave ``root`` (absolute paths, ``..``, links out)."""
    if not isinstance(rel, str) or not rel:
        raise DatasetError(f"{where}: file name must be a non-empty string (got {rel!r})")
    root = root.resolve()
    try:
        p = (root / rel).resolve()
    except (ValueError, OSError) as e:  # embedded NUL bytes, over-long names
        raise DatasetError(f"{where}: unusable file name {rel!r} ({e})") from None
    if p != root and root not in p.parents:
        raise DatasetError(f"{where}: path {rel!r} leaves the dataset folder {root}; refusing to read it")
    return p


def with_image_extension(p: Path, where: str) -> Path:
    """``p`` itself when it exists, else ``p`` with the first image extension that exists."""
    if p.is_file():
        return p
    for ext in IMAGE_EXTENSIONS_READ:
        q = p.with_name(p.name + ext)
        if q.is_file():
            return q
    raise DatasetError(f"{where}: image {p} not found")
