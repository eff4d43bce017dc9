"""Shared fixtures: the real datasets (skipped when absent) and tiny synthetic scenes."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def data_root() -> Path | None:
    """``$MVRECON_DATA`` or ``../shared/datasets`` beside the checkout, when present."""
    env = os.environ.get("MVRECON_DATA")
    for cand in ([Path(env)] if env else []) + [ROOT.parent / "shared" / "datasets"]:
        if cand.is_dir():
            return cand
    return None


def need_data(rel: str) -> Path:
    """Path of a shared dataset, or skip the test saying where it was looked for."""
    root = data_root()
    if root is None or not (root / rel).exists():
        pytest.skip(f"real dataset {rel} not found (set MVRECON_DATA or place ../shared/datasets)")
    return root / rel


def scene_set_args(overrides: dict) -> list[str]:
    """``--set key=value`` arguments of ``mvrecon scene`` for spec overrides."""
    return [arg for key, value in overrides.items() for arg in ("--set", f"{key}={value}")]


def render_scene(out: Path, overrides: dict, name: str = "dimple-box") -> Path:
    """Render a synthetic scene as a user would (``mvrecon scene NAME -o OUT --set ...``); returns ``out``."""
    import subprocess
    import sys

    argv = [sys.executable, "-m", "mvrecon.cli", "scene", name, "-o", str(out), "--quiet", *scene_set_args(overrides)]
    r = subprocess.run(argv, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


#: Turntable overrides for the CLI tests that render a scene: tiny (carve, browser report), and
#: small enough to reconstruct (demo, depth -> fuse).
TINY_CLI = {"rig.views": 8, "rig.second_ring_views": 4, "rig.width": 96, "rig.height": 72, "object.mesh_spacing": 0.02}
SMALL_CLI = {
    "rig.views": 10,
    "rig.second_ring_views": 5,
    "rig.width": 128,
    "rig.height": 96,
    "object.mesh_spacing": 0.01,
}

#: Overrides that make a turntable scene small enough for unit tests.
SMALL = {"rig.views": 12, "rig.second_ring_views": 6, "rig.width": 160, "rig.height": 120, "object.mesh_spacing": 0.008}


@pytest.fixture(scope="session")
def small_sphere():
    from mvrecon.scenes import build_scene

    return build_scene("sphere", {k: v for k, v in SMALL.items() if k != "object.mesh_spacing"})


@pytest.fixture(scope="session")
def small_dimple_box():
    from mvrecon.scenes import build_scene

    return build_scene("dimple-box", SMALL)
