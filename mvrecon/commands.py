"""Reconstruction commands of the CLI (carve, stereo, depth, fuse, reconstruct, demo)."""

from __future__ import annotations


def add_commands(sub, dataset_args, common_args) -> None:
    """Register the reconstruction commands on the ``mvrecon`` sub-parser."""
