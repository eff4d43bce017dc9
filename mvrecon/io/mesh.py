"""Mesh export: PLY (binary, vertex colours, normals), OBJ + MTL, GLB / glTF (Y-up, PBR material), STL.

Every file is written atomically. The glTF writer is mvrecon's own (not trimesh's exporter) so that
every GLB has what viewers need to show a scan as intended: an explicit non-metallic PBR material
(glTF's default material is fully metallic, which renders black without an environment map),
per-vertex normals (without them viewers shade facet by facet) and ``COLOR_0`` in linear light, as
the glTF specification defines it (mvrecon's colours are sRGB, like the images they come from).
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path
from typing import NamedTuple

import numpy as np
import trimesh

from ..errors import InputError
from .atomic import atomic_path

MESH_FORMATS = (".ply", ".obj", ".glb", ".gltf", ".stl")

#: Z-up (the synthetic scenes, most turntables) to glTF's Y-up: (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=float)

#: The glTF ``asset.generator`` of mvrecon's files; :func:`load_mesh` knows their colours are linear.
GENERATOR = "mvrecon"
#: Roughness of the exported material: a matte, diffuse scan (no mirror-like highlights).
ROUGHNESS = 0.9


def rotation_to_y(up) -> np.ndarray:
    """4x4 rotation taking the direction ``up`` to +Y (Rodrigues)."""
    u = np.asarray(up, float)
    u = u / np.linalg.norm(u)
    y = np.array([0.0, 1.0, 0.0])
    v = np.cross(u, y)
    c = float(u @ y)
    T = np.eye(4)
    if np.linalg.norm(v) < 1e-12:
        T[:3, :3] = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        return T
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    T[:3, :3] = np.eye(3) + vx + vx @ vx / (1 + c)
    return T


def decimate(mesh: trimesh.Trimesh, target_faces: int) -> trimesh.Trimesh:
    """Quadric-error decimation (Open3D) to about ``target_faces`` faces, keeping vertex colours."""
    import open3d as o3d

    if target_faces < 4:
        raise InputError(f"decimation target must be at least 4 faces (got {target_faces})")
    if len(mesh.faces) <= target_faces:
        return mesh
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(mesh.vertices, float)),
        o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)),
    )
    vc = getattr(mesh.visual, "vertex_colors", None)
    has_color = mesh.visual.kind == "vertex" and vc is not None and len(vc) == len(mesh.vertices)
    if has_color:
        m.vertex_colors = o3d.utility.Vector3dVector(np.asarray(vc)[:, :3] / 255.0)
    s = m.simplify_quadric_decimation(int(target_faces))
    out = trimesh.Trimesh(np.asarray(s.vertices), np.asarray(s.triangles), process=False)
    if has_color and s.has_vertex_colors():
        rgb = np.clip(np.asarray(s.vertex_colors) * 255, 0, 255).astype(np.uint8)
        out.visual.vertex_colors = np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])
    return out


def srgb_to_linear(c) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear light (IEC 61966-2-1), any shape, float64."""
    c = np.clip(np.asarray(c, float), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c) -> np.ndarray:
    """Linear-light values in [0, 1] to sRGB encoding (the inverse of :func:`srgb_to_linear`)."""
    c = np.clip(np.asarray(c, float), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def area_weighted_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals, each the area-weighted mean of its faces' normals.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int
        Counter-clockwise seen from outside, so that the normals point outward.

    Returns
    -------
    (N, 3) float32
        Unit vectors; a vertex in no face (or only in degenerate ones) gets +Z, since glTF
        requires every normal to be a unit vector.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    # the cross product's length is twice the face area: summing it weights each face by area
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    idx = f.ravel()  # each face's cross product goes to its three corners (bincount: fast scatter-add)
    acc = np.stack([np.bincount(idx, np.repeat(cross[:, c], 3), minlength=len(v)) for c in range(3)], axis=1)
    norm = np.linalg.norm(acc, axis=1)
    ok = norm > 0
    acc[ok] /= norm[ok, None]
    acc[~ok] = (0.0, 0.0, 1.0)
    return acc.astype(np.float32)


def _srgb_vertex_colors(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """(N, 3) uint8 sRGB vertex colours (face colours averaged to vertices), or None."""
    if mesh.visual.kind not in ("vertex", "face"):
        return None
    vc = np.asarray(mesh.visual.vertex_colors)
    return vc[:, :3].astype(np.uint8) if len(vc) == len(mesh.vertices) else None


def _texture(mesh: trimesh.Trimesh):
    """(uv (N, 2) float, PIL image) of a textured mesh, or None."""
    vis = mesh.visual
    if vis.kind != "texture" or getattr(vis, "uv", None) is None or len(vis.uv) != len(mesh.vertices):
        return None
    mat = vis.material
    img = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
    return None if img is None else (np.asarray(vis.uv, float), img)


def _png_bytes(img) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


class Surface(NamedTuple):
    """A mesh's triangles as written: outward winding where closed, area-weighted normals."""

    vertices: np.ndarray  #: (N, 3) float64
    faces: np.ndarray  #: (F, 3) int64, counter-clockwise seen from outside where the mesh is closed
    normals: np.ndarray  #: (N, 3) float32 unit vectors
    closed: bool  #: every edge in exactly two faces: viewers may cull back faces


def prepare(mesh: trimesh.Trimesh) -> Surface:
    """The :class:`Surface` of ``mesh`` (which is not changed).

    A closed mesh with inward winding (negative volume) has its faces flipped, so that the
    normals point out; an open mesh keeps its winding (it has no inside to test against).
    """
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    # closed: every undirected edge shared by exactly two faces (as trimesh's is_watertight)
    e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e[:, 0] * len(v) + e[:, 1], return_counts=True)
    closed = bool(len(f) and np.all(counts == 2))
    # signed volume (divergence theorem): negative when the faces wind inward
    if closed and np.einsum("ij,ij->", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])) < 0:
        f = f[:, ::-1].copy()
    return Surface(v, f, area_weighted_normals(v, f), closed)


class _Bin:
    """The binary buffer of a glTF file under construction: 4-byte aligned views and accessors."""

    def __init__(self, gltf: dict):
        self.gltf, self.chunks, self.size = gltf, [], 0

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = (-len(data)) % 4
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        self.gltf["bufferViews"].append(view)
        return len(self.gltf["bufferViews"]) - 1

    def accessor(self, arr: np.ndarray, kind: str, *, target: int = 34962, minmax: bool = False) -> int:
        ctype = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125}[arr.dtype]
        acc = {"bufferView": self.view(arr.tobytes(), target), "componentType": ctype, "count": len(arr), "type": kind}
        if kind == "SCALAR":
            acc["count"] = arr.size
        if minmax:
            acc["min"], acc["max"] = arr.min(axis=0).tolist(), arr.max(axis=0).tolist()
        self.gltf["accessors"].append(acc)
        return len(self.gltf["accessors"]) - 1

    def data(self) -> bytes:
        return b"".join(self.chunks)


def gltf_parts(mesh: trimesh.Trimesh, name: str = "mesh") -> tuple[dict, bytes]:
    """The glTF 2.0 JSON and binary buffer of one mesh, as mvrecon writes it.

    One node, one triangle primitive with ``POSITION``, ``NORMAL`` (area-weighted, outward) and
    either ``COLOR_0`` (float32 linear RGB, converted from the sRGB vertex colours; alpha is
    dropped, the material is opaque) or ``TEXCOORD_0`` with the texture as ``baseColorTexture``;
    one material: base colour white (the colours show as they are; light grey without colours),
    ``metallicFactor`` 0, ``roughnessFactor`` :data:`ROUGHNESS`, double-sided only when the mesh
    is open. The mesh is used as given (no axis change) and is not modified.

    Returns
    -------
    gltf : dict
        The JSON document, with ``buffers[0].byteLength`` set and no ``uri``.
    bin : bytes
        The buffer, 4-byte aligned.
    """
    surf = prepare(mesh)
    tex = _texture(mesh)
    rgb = None if tex is not None else _srgb_vertex_colors(mesh)
    # white lets the colours show as they are; an uncoloured mesh gets a light grey (sRGB 0.8), so
    # that lit faces do not all saturate to white and the shading still shows the shape
    base = [1.0, 1.0, 1.0, 1.0] if tex is not None or rgb is not None else [*srgb_to_linear([0.8] * 3), 1.0]
    pbr = {"baseColorFactor": [float(c) for c in base], "metallicFactor": 0.0, "roughnessFactor": ROUGHNESS}
    material = {"name": "mvrecon-diffuse", "pbrMetallicRoughness": pbr, "doubleSided": not surf.closed}
    gltf = {
        "asset": {"version": "2.0", "generator": GENERATOR},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "primitives": [{"attributes": {}, "mode": 4, "material": 0}]}],
        "materials": [material],
        "accessors": [],
        "bufferViews": [],
    }
    b = _Bin(gltf)
    prim = gltf["meshes"][0]["primitives"][0]
    attrs = prim["attributes"]
    attrs["POSITION"] = b.accessor(surf.vertices.astype(np.float32), "VEC3", minmax=True)
    attrs["NORMAL"] = b.accessor(surf.normals, "VEC3")
    if rgb is not None:
        attrs["COLOR_0"] = b.accessor(srgb_to_linear(rgb / 255.0).astype(np.float32), "VEC3")
    if tex is not None:
        uv, img = tex
        # glTF's texture origin is the image's top-left corner, trimesh's the bottom-left
        attrs["TEXCOORD_0"] = b.accessor(np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32), "VEC2")
        gltf["images"] = [{"bufferView": b.view(_png_bytes(img)), "mimeType": "image/png"}]
        gltf["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}]
        gltf["textures"] = [{"sampler": 0, "source": 0}]
        pbr["baseColorTexture"] = {"index": 0}
    prim["indices"] = b.accessor(surf.faces.astype(np.uint32).ravel(), "SCALAR", target=34963)
    data = b.data()
    gltf["buffers"] = [{"byteLength": len(data)}]
    return gltf, data


def glb_bytes(mesh: trimesh.Trimesh, name: str = "mesh") -> bytes:
    """A binary glTF (GLB) of ``mesh`` as :func:`gltf_parts` describes it (axes as given)."""
    gltf, data = gltf_parts(mesh, name)
    js = json.dumps(gltf, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)  # the JSON chunk is padded with spaces, the BIN chunk with zeros
    total = 12 + 8 + len(js) + 8 + len(data)
    return b"".join(
        [
            struct.pack("<4sII", b"glTF", 2, total),
            struct.pack("<II", len(js), 0x4E4F534A),
            js,
            struct.pack("<II", len(data), 0x004E4942),
            data,
        ]
    )


def gltf_text(mesh: trimesh.Trimesh, name: str = "mesh") -> str:
    """A self-contained glTF (JSON, buffer as a base64 data URI) of ``mesh``."""
    import base64

    gltf, data = gltf_parts(mesh, name)
    gltf["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(data).decode()
    return json.dumps(gltf, separators=(",", ":"))


def _fmt_rows(arr: np.ndarray, prefix: str, fmt: str) -> str:
    """Lines ``prefix a b c`` for the rows of ``arr``, formatted with ``fmt`` (one per column)."""
    if len(arr) == 0:
        return ""
    buf = io.StringIO()
    np.savetxt(buf, arr, fmt=fmt, delimiter=" ")
    return "".join(prefix + line for line in buf.getvalue().splitlines(keepends=True))


def obj_files(mesh: trimesh.Trimesh, stem: str) -> dict[str, bytes]:
    """The files of a Wavefront OBJ: ``<stem>.obj``, ``<stem>.mtl`` and, when textured, ``<stem>.png``.

    The material is a plain diffuse white (``Kd 1 1 1``, ``Ks 0 0 0``, ``illum 1``: no specular
    highlight), so that vertex colours (written as ``v x y z r g b``, sRGB in [0, 1], the common
    extension) or the texture (``map_Kd``) show as they are; ``vn`` holds the area-weighted normals.
    """
    surf = prepare(mesh)
    tex = _texture(mesh)
    rgb = None if tex is not None else _srgb_vertex_colors(mesh)
    v = surf.vertices
    head = f"# written by {GENERATOR}\nmtllib {stem}.mtl\n"
    verts = _fmt_rows(v if rgb is None else np.column_stack([v, rgb / 255.0]), "v ", "%.7g")
    body = [head, verts, _fmt_rows(surf.normals, "vn ", "%.6f")]
    f = surf.faces + 1
    if tex is not None:
        body.append(_fmt_rows(tex[0], "vt ", "%.7g"))
        face_fmt, cols = "%d/%d/%d", np.repeat(f, 3, axis=1)
    else:
        face_fmt, cols = "%d//%d", np.repeat(f, 2, axis=1)
    body.append(f"usemtl {stem}\n")
    body.append(_fmt_rows(cols, "f ", " ".join([face_fmt] * 3)))
    mtl = f"# written by {GENERATOR}\nnewmtl {stem}\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nNs 1\nd 1\nillum 1\n"
    files = {f"{stem}.obj": "".join(body).encode()}
    if tex is not None:
        mtl += f"map_Kd {stem}.png\n"
        files[f"{stem}.png"] = _png_bytes(tex[1])
    files[f"{stem}.mtl"] = mtl.encode()
    return files


def mesh_files(mesh: trimesh.Trimesh, path: str | Path, *, up="z", recenter: bool = False) -> dict[Path, bytes]:
    """Every file a mesh output consists of, encoded: ``{path: bytes}`` (OBJ adds its MTL and texture).

    Companions come first and ``path`` last, the order to publish them in. Arguments as :func:`save_mesh`.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MESH_FORMATS:
        raise InputError(f"{path}: unknown mesh format {ext!r}; use one of {', '.join(MESH_FORMATS)}")
    if isinstance(up, str) and up not in ("z", "y", "keep"):
        raise InputError(f"up must be 'z', 'y', 'keep' or a vector (got {up!r})")
    if len(mesh.faces) == 0:
        raise InputError(f"{path}: the mesh is empty; nothing to write")
    out = mesh.copy()
    if recenter:
        out.apply_translation(-out.bounds.mean(axis=0))
    if ext in (".glb", ".gltf") and not (isinstance(up, str) and up in ("y", "keep")):
        out.apply_transform(Z_UP_TO_Y_UP if isinstance(up, str) else rotation_to_y(up))
    if ext == ".obj":
        files = obj_files(out, path.stem)
        main = files.pop(f"{path.stem}.obj")
        # companions first: a complete OBJ always finds its MTL and texture
        return {**{path.with_name(name): data for name, data in files.items()}, path: main}
    if ext == ".ply":
        surf = prepare(out)
        out.faces, out.vertex_normals = surf.faces, surf.normals
        data = trimesh.exchange.ply.export_ply(out, encoding="binary", vertex_normal=True)
    elif ext == ".glb":
        data = glb_bytes(out, path.stem)
    elif ext == ".gltf":
        data = gltf_text(out, path.stem)
    else:
        data = out.export(file_type=ext[1:])
    return {path: data if isinstance(data, bytes) else data.encode()}


def save_mesh(
    mesh: trimesh.Trimesh,
    path: str | Path,
    *,
    overwrite: bool = True,
    up="z",
    recenter: bool = False,
) -> Path:
    """Write a mesh; the extension chooses the format. Written to a temporary file, then renamed.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Vertex colours (sRGB, uint8) or a texture (UV + image) are written where the format
        holds them. A closed mesh with inward winding (negative volume) is written outward.
    path : path
        ``.ply`` (binary, vertex colours and normals), ``.obj`` (with ``<stem>.mtl`` beside it,
        and ``<stem>.png`` when textured), ``.glb`` or ``.gltf`` (non-metallic material, normals,
        linear ``COLOR_0``: see :func:`gltf_parts`) or ``.stl``.
    overwrite : bool
        Replace existing files (for OBJ, also the MTL and texture beside it).
    up : {"z", "y", "keep"} or (3,) vector
        The dataset's up direction; glTF exports are rotated so that it becomes glTF's +Y,
        unless ``"keep"`` (or ``"y"``, already Y-up). Other formats keep the dataset's axes.
    recenter : bool
        Move the bounding-box centre to the origin (GLB viewers frame the origin).

    Returns
    -------
    Path
        ``path``.
    """
    from .atomic import refuse_existing

    files = mesh_files(mesh, path, up=up, recenter=recenter)
    for p in files:
        refuse_existing(p, overwrite)
    for p, data in files.items():
        with atomic_path(p, overwrite) as tmp:
            tmp.write_bytes(data)
    return Path(path)


def read_gltf(path: str | Path) -> tuple[dict, bytes | None]:
    """The JSON document and the binary buffer (None when external or absent) of a GLB or glTF file."""
    import base64

    raw = Path(path).read_bytes()
    if raw[:4] == b"glTF":
        (jlen,) = struct.unpack("<I", raw[12:16])
        gltf = json.loads(raw[20 : 20 + jlen])
        rest = raw[20 + jlen :]
        return gltf, (rest[8 : 8 + struct.unpack("<I", rest[:4])[0]] if len(rest) >= 8 else None)
    gltf = json.loads(raw)
    uri = (gltf.get("buffers") or [{}])[0].get("uri", "")
    return gltf, (base64.b64decode(uri.split(",", 1)[1]) if uri.startswith("data:") else None)


def gltf_accessor(gltf: dict, data: bytes, index: int) -> np.ndarray:
    """A tightly packed float32 / uint32 / uint16 / uint8 accessor of a glTF buffer, shape (count, components)."""
    acc = gltf["accessors"][index]
    view = gltf["bufferViews"][acc["bufferView"]]
    dtype = np.dtype({5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[acc["componentType"]])
    comps = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    if view.get("byteStride", dtype.itemsize * comps) != dtype.itemsize * comps:
        raise ValueError("interleaved glTF buffers are not supported")
    return np.frombuffer(data, dtype, acc["count"] * comps, start).reshape(acc["count"], comps)


def _own_gltf_colors(path: Path, n_vertices: int) -> np.ndarray | None:
    """sRGB uint8 (N, 4) vertex colours of a glTF mvrecon wrote (its ``COLOR_0`` is linear), else None."""
    try:
        gltf, data = read_gltf(path)
    except (ValueError, KeyError, IndexError, struct.error):
        return None
    if not str(gltf.get("asset", {}).get("generator", "")).startswith(GENERATOR) or data is None:
        return None
    prims = [p for m in gltf.get("meshes", []) for p in m["primitives"]]
    if len(prims) != 1 or "COLOR_0" not in prims[0]["attributes"]:
        return None
    lin = gltf_accessor(gltf, data, prims[0]["attributes"]["COLOR_0"])[:, :3]
    if len(lin) != n_vertices:
        return None
    rgb = np.round(linear_to_srgb(lin) * 255).astype(np.uint8)
    return np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a mesh file (any format trimesh reads) as one Trimesh.

    Vertex colours come back sRGB (uint8), as :func:`save_mesh` takes them: the linear ``COLOR_0``
    of the glTF files mvrecon writes is converted back, so that a round trip keeps the colours.
    Other glTF files' colours are as trimesh reads them.
    """
    from ..errors import DatasetError

    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: mesh file not found")
    try:
        m = trimesh.load(p, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types on bad files
        raise DatasetError(f"{p}: not a readable mesh ({e})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise DatasetError(f"{p}: no triangles in the file")
    if m.visual.kind == "texture" and getattr(m.visual, "uv", None) is None:
        # a material without a texture (mvrecon's OBJ and glTF files): trimesh then drops the
        # vertex colours, which it keeps when told to skip the material
        m = trimesh.load(p, force="mesh", process=False, skip_materials=True)
    if p.suffix.lower() in (".glb", ".gltf"):
        rgba = _own_gltf_colors(p, len(m.vertices))
        if rgba is not None:
            m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=rgba)
    return m
