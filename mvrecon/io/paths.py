"""Resolving file names found inside dataset manifests, safely."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import DatasetError
from .images import IMAGE_EXTENSIONS_READ


def inside(root: Path, rel: str, where: str) -> Path:
    """``root / rel``, refusing names that leave ``root`` (absolute paths, ``..``).

    The check is on the name, not on where links lead: a manifest may not name a file outside its
    folder, but a folder the user assembled from symbolic links to files elsewhere loads.
    """
    if not isinstance(rel, str) or not rel:
        raise DatasetError(f"{where}: file name must be a non-empty string (got {rel!r})")
    root = root.resolve()
    try:
        p = Path(os.path.normpath(root / rel))
    except (ValueError, OSError) as e:  # names the OS cannot hold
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
