"""A seeded family of turntable scenes for validating the photo-consistency carvers.

Each seed draws one scene spec (:func:`family_spec`): a box with a dimple and a side
pocket or a three-tier round cake (random proportions), a solid noise albedo (random
feature size, octaves, contrast, tint) or a natural image from ``skimage.data``
projected on the object, a random light and ambient share, additive image noise, a
per-view exposure jitter, 12 to 48 views on one or two rings and an image size from
320x240 to 640x480. The effects of real captures are drawn too, from a second stream
(:func:`_photo_effects`, so that the draws above are those of the family before them):
a specular highlight on half of the seeds, white-balance jitter, a loose hand-measured
box and masks with boundary errors (mostly grown, sometimes cutting into the object).

Seeds are split in two: :data:`TUNE_SEEDS`, on which defaults may be chosen, and
:data:`REPORT_SEEDS`, which are only reported (``scripts/bench_carving.py``). Choosing a
default by looking at a report seed defeats the split.
"""

from __future__ import annotations

import numpy as np

from .catalog import build_scene
from .textures import IMAGES

#: Seeds that defaults may be chosen on (0-15 at first; 16-31 added for the carvers' inward test,
#: 32-47 for their cross-section footprint: docs/carving.md).
TUNE_SEEDS = tuple(range(0, 48))
#: Seeds that are only reported, never tuned on.
REPORT_SEEDS = tuple(range(100, 116))

_SIZES = ((320, 240), (480, 360), (640, 480))


def _object(rng: np.random.Generator) -> dict:
    if rng.random() < 0.5:
        size = [float(rng.uniform(0.6, 1.0)), float(rng.uniform(0.5, 0.8)), float(rng.uniform(0.35, 0.6))]
        r = float(rng.uniform(0.14, 0.24))
        pocket = [
            float(rng.uniform(0.2, 0.45) * size[0]),
            float(rng.uniform(0.2, 0.35) * size[1]),
            float(rng.uniform(0.3, 0.5) * size[2]),
        ]
        depth = float(min(rng.uniform(0.06, 0.12), 0.8 * r, 0.3 * size[2]))
        return dict(shape="dimple_box", size=size, dimple_radius=r, dimple_depth=depth, pocket=pocket)
    r0 = float(rng.uniform(0.4, 0.55))
    r1 = r0 * float(rng.uniform(0.6, 0.75))
    r2 = r1 * float(rng.uniform(0.5, 0.7))
    heights = [float(h) for h in rng.uniform(0.12, 0.22, 3)]
    slope = float(rng.uniform(0.0, 0.15)) if rng.random() < 0.5 else 0.0
    return dict(shape="wedding_cake", radii=[r0, r1, r2], heights=heights, slope=slope, round=True)


def _texture(rng: np.random.Generator) -> dict:
    if rng.random() < 0.5:
        return dict(
            kind="noise",
            scale=float(rng.uniform(0.03, 0.12)),
            octaves=int(rng.integers(2, 5)),
            contrast=float(rng.uniform(0.5, 1.0)),
            tint=[float(t) for t in rng.uniform(0.6, 1.0, 3)],
            seed=int(rng.integers(0, 1000)),
        )
    return dict(
        kind="image",
        name=str(IMAGES[int(rng.integers(len(IMAGES)))]),
        scale=float(rng.uniform(0.3, 1.0)),
        contrast=float(rng.uniform(0.6, 1.0)),
    )


def _photo_effects(seed: int, width: int) -> tuple[dict, dict, dict]:
    """Render, box and mask settings of real captures for seed ``seed`` (see the module docstring).

    Mask errors are drawn in pixels of a 640-pixel-wide image and scaled to ``width``: a
    segmentation's error is a share of the object's image, not a fixed number of pixels.
    """
    rng = np.random.default_rng([13, seed, 1])
    px = width / 640.0
    glossy = rng.random() < 0.5
    render = dict(
        specular=float(rng.uniform(0.1, 0.3)) if glossy else 0.0,
        shininess=float(rng.uniform(15.0, 60.0)),
        white_balance_jitter=float(rng.uniform(0.0, 0.04)),
    )
    box = dict(pad=0.05, loose=float(rng.uniform(0.0, 0.3)))
    masks = dict(
        error=float(rng.uniform(0.3, 1.5) * px),
        bias=float(rng.uniform(-0.2, 0.8) * px),
        scale=float(rng.uniform(4.0, 12.0) * px),
    )
    return render, box, masks


def family_spec(seed: int) -> dict:
    """The scene spec of one family member (deterministic in ``seed``)."""
    rng = np.random.default_rng([13, seed])
    obj = _object(rng)
    obj["mesh_spacing"] = 0.006
    width, height = _SIZES[int(rng.integers(len(_SIZES)))]
    views = int(rng.integers(12, 49))
    second = int(views // 2) if rng.random() < 0.5 else 0
    az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(30, 80))
    effects, box, masks = _photo_effects(seed, width)
    light = [float(np.cos(az) * np.cos(el)), float(np.sin(az) * np.cos(el)), float(np.sin(el))]
    return {
        "name": f"family-{seed}",
        "object": obj,
        "texture": _texture(rng),
        "rig": dict(
            kind="turntable",
            views=views - second,
            radius=3.0,
            elevation=float(rng.uniform(15, 35)),
            second_ring_views=second,
            second_ring_elevation=float(rng.uniform(45, 65)),
            width=width,
            height=height,
            fov=30.0,
            phase=float(rng.uniform(0, 1)),
        ),
        "render": dict(
            light=light,
            ambient=float(rng.uniform(0.2, 0.5)),
            supersample=2,
            noise=float(rng.uniform(0.0, 0.02)),
            exposure_jitter=float(rng.uniform(0.0, 0.15)),
            seed=int(seed),
            **effects,
        ),
        "box": box,
        "masks": masks,
    }


def build_family_scene(seed: int, overrides: dict | None = None, progress: bool = False):
    """Render family member ``seed`` (see :func:`~mvrecon.scenes.build_scene` for the return values)."""
    return build_scene(family_spec(seed), overrides, progress=progress)


def cached_family_scene(seed: int, cache_dir=None):
    """:func:`build_family_scene`, kept as a pickle under ``cache_dir`` (default ``~/.cache/mvrecon/family``).

    The file name holds a hash of the spec, so a changed family renders afresh.
    """
    import hashlib
    import json
    import pickle
    from pathlib import Path

    spec = family_spec(seed)
    key = hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]
    d = Path(cache_dir) if cache_dir else Path.home() / ".cache" / "mvrecon" / "family"
    f = d / f"{seed}-{key}.pkl"
    if f.is_file():
        with f.open("rb") as fh:
            return pickle.load(fh)
    out = build_family_scene(seed)
    d.mkdir(parents=True, exist_ok=True)
    tmp = f.with_suffix(".tmp")
    with tmp.open("wb") as fh:
        pickle.dump(out, fh, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(f)
    return out
