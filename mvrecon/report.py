"""Self-contained HTML report: inputs, intermediate maps, renders of the meshes, metrics, timings, parameters.

Images are PNGs embedded as data URIs, so the file opens anywhere without a network
or neighbouring files. Meshes are rendered by the project's own ray casting (no display needed).
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from .camera import Camera
from .dataset import Dataset
from .evaluate.raycast import MeshCaster
from .io.atomic import write_text
from .io.mesh import decimate, mesh_files
from .methods import Result
from .viewer import viewer_html

# Viridis anchors (matplotlib's colormap sampled at 9 points), interpolated linearly.
_VIRIDIS = (
    np.array(
        [
            [68, 1, 84],
            [71, 44, 122],
            [59, 81, 139],
            [44, 113, 142],
            [33, 144, 141],
            [39, 173, 129],
            [92, 200, 99],
            [170, 220, 50],
            [253, 231, 37],
        ],
        float,
    )
    / 255
)


def colormap(
    values: np.ndarray, lo: float | None = None, hi: float | None = None, invalid=(0.15, 0.15, 0.15)
) -> tuple[np.ndarray, float, float]:
    """Viridis colours (H, W, 3) of a scalar map; non-finite or non-positive-where-invalid pixels grey."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    if lo is None or hi is None:
        vals = v[ok]
        lo, hi = (float(np.percentile(vals, 1)), float(np.percentile(vals, 99))) if vals.size else (0.0, 1.0)
    if hi <= lo:
        hi = lo + 1e-9
    t = np.clip((np.where(ok, v, lo) - lo) / (hi - lo), 0, 1) * (len(_VIRIDIS) - 1)
    i = np.minimum(t.astype(int), len(_VIRIDIS) - 2)
    f = (t - i)[..., None]
    rgb = _VIRIDIS[i] * (1 - f) + _VIRIDIS[i + 1] * f
    rgb[~ok] = invalid
    return rgb, lo, hi


def png_uri(img: np.ndarray, max_side: int = 480) -> str:
    """A float [0, 1] or uint8 image as a base64 PNG data URI, downscaled to ``max_side``."""
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0, 1) * 255).round().astype(np.uint8)
    im = Image.fromarray(a)
    s = max(im.size)
    if s > max_side:
        im = im.resize((max(1, im.size[0] * max_side // s), max(1, im.size[1] * max_side // s)), Image.LANCZOS)
    buf = io.BytesIO()
    im.save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def render_mesh(mesh: trimesh.Trimesh, camera: Camera, light=(0.3, -0.4, 0.85)) -> np.ndarray:
    """Shaded render (H, W, 3) of a mesh: vertex colours (or grey) times Lambert and a head light."""
    caster = MeshCaster(mesh)
    r = caster.cast(camera)
    face = r["face"]
    hit = face >= 0
    n = r["normal"]
    ldir = np.asarray(light, float) / np.linalg.norm(light)
    view = -camera.axis
    lam = 0.25 + 0.45 * np.abs(n @ ldir) + 0.3 * np.abs(n @ view)
    img = np.full((*face.shape, 3), 1.0)
    col = np.full((len(mesh.faces), 3), 0.75)
    vc = getattr(mesh.visual, "vertex_colors", None)
    if vc is not None and len(vc) == len(mesh.vertices) and mesh.visual.kind == "vertex":
        col = vc[:, :3][mesh.faces].mean(axis=1) / 255.0
    img[hit] = np.clip(col[face[hit]] * lam[hit, None], 0, 1)
    return img


def mesh_views(bbox, n: int = 4, width: int = 360, height: int = 270, up=(0, 0, 1)) -> list[Camera]:
    """Cameras around the box looking at its centre, from above the equator."""
    lo, hi = (np.asarray(b, float) for b in bbox)
    c = (lo + hi) / 2
    r = 1.6 * float(np.linalg.norm(hi - lo))
    cams = []
    for k in range(n):
        a = 2 * np.pi * (k + 0.125) / n
        eye = c + r * np.array([np.cos(a) * 0.8, np.sin(a) * 0.8, 0.6])
        cams.append(Camera.look_at(eye, c, up, width=width, height=height, fov_deg=40))
    return cams


def _table(rows: list[tuple], header: tuple) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(x))}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _fmt(x) -> str:
    if isinstance(x, float | np.floating):
        return f"{x:.4g}"
    return str(x)


def _figure(uri: str, caption: str) -> str:
    cap = html.escape(caption)
    return f'<figure><img src="{uri}" alt="{cap}"><figcaption>{cap}</figcaption></figure>'


def _colorbar(lo: float, hi: float, label: str) -> str:
    bar = colormap(np.tile(np.linspace(lo, hi, 256), (12, 1)), lo, hi)[0]
    return (
        f'<div class="bar"><span>{lo:.4g}</span><img src="{png_uri(bar, 256)}" alt="colour bar {label}">'
        f"<span>{hi:.4g}</span> {html.escape(label)}</div>"
    )


def _inputs_section(ds: Dataset, sel: list[int]) -> list[str]:
    parts = ["<h2>Input views</h2><div class='grid'>"]
    parts += [_figure(png_uri(ds.views[i].image, 240), ds.views[i].name) for i in sel]
    parts.append("</div>")
    if any(ds.views[i].mask is not None for i in sel):
        parts.append("<h2>Masks</h2><div class='grid'>")
        for i in sel:
            m = ds.views[i].mask
            if m is not None:
                tag = "" if ds.views[i].mask_reliable else " (unreliable)"
                parts.append(_figure(png_uri(m.astype(np.float32), 240), ds.views[i].name + tag))
        parts.append("</div>")
    return parts


def _depth_section(ds: Dataset, res: Result, sel: list[int]) -> list[str]:
    """Depth, confidence and (with ground truth) |error| maps of a few views, with colour bars."""
    dres = res.depths
    parts = [f"<h2>{html.escape(res.title)}: depth maps</h2><div class='grid'>"]
    for i in sel[:4]:
        name = ds.views[i].name
        d = np.where(dres.depths[i] > 0, dres.depths[i], np.nan)
        rgb, lo, hi = colormap(d)
        parts.append(_figure(png_uri(rgb, 320), f"depth {name}") + _colorbar(lo, hi, "depth"))
        crgb, _, _ = colormap(dres.confs[i], 0.0, 1.0)
        parts.append(_figure(png_uri(crgb, 320), f"confidence {name}") + _colorbar(0.0, 1.0, "confidence"))
        normals = getattr(dres, "normals", None)
        if normals:
            # camera-frame normals as colours: x (right) -> red, y (down) -> green, z (forward) -> blue
            n = np.where((dres.depths[i] > 0)[..., None], 0.5 + 0.5 * normals[i], 1.0).astype(np.float32)
            parts.append(_figure(png_uri(n, 320), f"normal {name} (x, y, z in the camera -> R, G, B)"))
        gt = ds.views[i].depth
        if gt is not None:
            err = np.where((gt > 0) & (dres.depths[i] > 0), np.abs(dres.depths[i] - gt), np.nan)
            hi_e = float(np.nanpercentile(err, 95)) if np.isfinite(err).any() else 1.0
            ergb, lo_e, hi_e = colormap(err, 0.0, max(hi_e, 1e-6))
            parts.append(_figure(png_uri(ergb, 320), f"|depth error| {name}") + _colorbar(lo_e, hi_e, "error"))
    parts.append("</div>")
    return parts


#: Faces of the mesh in the report's interactive viewer (decimated for the page's size).
VIEWER_FACES = 60_000


def _viewer(ds: Dataset, mesh, first: bool) -> str:
    """A mesh in the vendored three.js viewer, Y-up and centred, decimated to :data:`VIEWER_FACES`.

    A textured mesh is shown as it is (texturing already decimated it; its atlas would not survive).
    """
    if getattr(mesh.visual, "kind", None) != "texture":
        mesh = decimate(mesh, VIEWER_FACES)
    glb = mesh_files(mesh, Path("mesh.glb"), up=ds.up, recenter=True)[Path("mesh.glb")]
    return "<p>3D view: drag to orbit, wheel to zoom</p>" + viewer_html(glb, height=420, include_library=first)


def _mesh_section(ds: Dataset, res: Result, first: bool = True) -> list[str]:
    """The interactive 3D view, renders from four viewpoints and the method's parameters."""
    parts = [f"<h2>{html.escape(res.title)}: mesh</h2>", _viewer(ds, res.mesh, first), "<div class='grid'>"]
    box = ds.bbox if ds.bbox is not None else res.mesh.bounds
    for k, cam in enumerate(mesh_views(box)):
        parts.append(_figure(png_uri(render_mesh(res.mesh, cam)), f"{res.title} view {k + 1}"))
    parts.append("</div>")
    params = sorted((k, v) for k, v in res.params.items() if not isinstance(v, dict | list))
    parts.append(f"<h3>{html.escape(res.title)}: parameters</h3>" + _table(params, ("parameter", "value")))
    return parts


def _sfm_section(sfm: dict) -> str:
    """The cameras' origin: what structure from motion registered, its error and the scale caveat."""
    rows = [
        ("images registered", f"{sfm.get('registered')} / {sfm.get('images')}"),
        ("mapper", sfm.get("mapper")),
        ("camera model", sfm.get("camera_model")),
        ("mean reprojection error (px)", sfm.get("mean_reprojection_error_px")),
        ("3D points", sfm.get("points")),
        ("scale", sfm.get("scale_note")),
        ("workspace", sfm.get("workspace")),
    ]
    return "<h2>Structure from motion</h2>" + _table(rows, ("", "value"))


def _summary_tables(results: Sequence[Result]) -> str:
    metric_rows, timing_rows = [], []
    for r in results:
        m = r.metrics
        keys = ("accuracy", "completeness", "fscore", "chamfer", "silhouette_iou")
        metric_rows.append((r.title, *(m.get(k, "-") for k in keys), len(r.mesh.faces)))
        timing_rows += [(r.title, stage, sec) for stage, sec in r.timings.items()]
    header = ("method", "accuracy (90 %)", "completeness", "F-score", "Chamfer", "silhouette IoU", "faces")
    return (
        "<h2>Metrics</h2>"
        + _table(metric_rows, header)
        + "<p>Accuracy: distance within which 90 % of the reconstruction lies from the ground truth; "
        "completeness: share of the ground truth seen by two or more views within "
        "1.25 % of the object size (Seitz et al. 2006).</p>"
        + "<h2>Timings (s)</h2>"
        + _table(timing_rows, ("method", "stage", "seconds"))
    )


_STYLE = (
    "body{font-family:sans-serif;margin:2em;max-width:1400px}table{border-collapse:collapse;margin:1em 0}"
    "td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}.grid{display:flex;flex-wrap:wrap;gap:8px}"
    "figure{margin:0}figcaption{font-size:12px;color:#555}.bar{font-size:12px;display:flex;gap:4px;"
    "align-items:center}.bar img{width:160px;height:10px}"
)


def write_report(
    path: str | Path,
    ds: Dataset,
    results: Sequence[Result],
    run: dict,
    *,
    dataset_label: str | None = None,
    textured=None,
    max_views: int = 12,
    progress: bool = True,
) -> Path:
    """Write ``report.html``: inputs, masks, depth maps, mesh renders, metrics, timings, parameters, versions.

    Parameters
    ----------
    results : sequence of Result
        One per method (:class:`mvrecon.methods.Result`).
    run : dict
        ``run.json`` content (command, versions, ...).
    dataset_label : str, optional
        The dataset as the user named it (default ``ds.root``).
    textured : trimesh.Trimesh, optional
        The texture-mapped mesh (``reconstruct --texture``), shown in a 3D view of its own.

    ``run["sfm"]`` (cameras from structure from motion) adds a section with its report.
    """
    from tqdm import tqdm

    label = dataset_label if dataset_label is not None else str(ds.root)
    parts = [
        f"<h1>mvrecon report</h1><p>Dataset <code>{html.escape(label)}</code> ({ds.format}), "
        f"{len(ds)} views, box from {html.escape(ds.bbox_source)}, masks from "
        f"{html.escape(ds.mask_source)}.</p>",
        _summary_tables(results),
    ]
    if run.get("sfm"):
        parts.append(_sfm_section(run["sfm"]))
    step = max(1, len(ds) // max_views)
    sel = list(range(0, len(ds), step))[:max_views]
    parts += _inputs_section(ds, sel)
    for k, r in enumerate(tqdm(results, desc="report", unit="method", disable=not progress, leave=False)):
        if r.depths is not None:
            parts += _depth_section(ds, r, sel)
        parts += _mesh_section(ds, r, first=k == 0)
    if textured is not None:
        parts += ["<h2>Texture-mapped mesh (mesh_textured.glb)</h2>", _viewer(ds, textured, first=not results)]
    parts.append("<h2>Versions</h2>" + _table(sorted(run.get("versions", {}).items()), ("package", "version")))
    if run.get("command"):
        parts.append(f"<h2>Command</h2><pre>{html.escape(' '.join(run['command']))}</pre>")
    doc = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>mvrecon report</title><style>{_STYLE}"
        f"</style></head><body>{''.join(parts)}</body></html>"
    )
    return write_text(path, doc)
