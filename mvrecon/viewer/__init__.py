"""A self-contained 3D viewer for GLB meshes: three.js inlined, no network, one HTML snippet.

The vendored three.js release (:data:`THREE_VERSION`, MIT licence in ``three/LICENSE``) lives in
``three/`` as published on npm (``npm pack three@0.185.1``: ``build/three.core.min.js``,
``build/three.module.min.js``, ``examples/jsm/loaders/GLTFLoader.js`` with the two utilities it
imports, ``examples/jsm/controls/OrbitControls.js``). The snippet maps the module names to data
URLs in an import map, so the page works from ``file://`` and offline, and the same code runs in
the report and in the browser test that checks the rendered colours.

After the first frame the viewer's element carries ``data-status="rendered"``,
``data-mean-rgb="R G B"`` (mean sRGB colour, 0-255, of the pixels the object covers fully) and
``data-object-pixels``, or ``data-status="error"`` and ``data-error``: what the test reads.
"""

from __future__ import annotations

import base64
import html
import itertools
import json
import math
import urllib.parse
from functools import cache
from importlib import resources

THREE_VERSION = "0.185.1"

#: Import-map name -> (vendored file, {specifier in the file: import-map name}). Relative imports
#: cannot resolve against a data URL, so they are rewritten to the names mapped here.
_MODULES = {
    "three/core": ("three.core.min.js", {}),
    "three": ("three.module.min.js", {'"./three.core.min.js"': '"three/core"'}),
    "three/addons/BufferGeometryUtils.js": ("BufferGeometryUtils.js", {}),
    "three/addons/SkeletonUtils.js": ("SkeletonUtils.js", {}),
    "three/addons/GLTFLoader.js": (
        "GLTFLoader.js",
        {
            "'../utils/BufferGeometryUtils.js'": "'three/addons/BufferGeometryUtils.js'",
            "'../utils/SkeletonUtils.js'": "'three/addons/SkeletonUtils.js'",
        },
    ),
    "three/addons/OrbitControls.js": ("OrbitControls.js", {}),
}

#: Printable ASCII stays as it is in the data URLs, except ``%`` (escapes) and ``#`` (fragment).
_SAFE = "".join(chr(i) for i in range(0x20, 0x7F) if chr(i) not in "%#")
_ids = itertools.count()


def vendored_file(name: str) -> str:
    """The text of one vendored three.js file (``three/<name>``, e.g. ``"LICENSE"``)."""
    return resources.files(__name__).joinpath("three", name).read_text(encoding="utf-8")


@cache
def library_html() -> str:
    """The import map that provides ``three`` and its add-ons to the viewers' module scripts.

    Once per page, before the first viewer (an import map must precede every module script).
    """
    imports = {}
    for name, (fname, rewrites) in _MODULES.items():
        src = vendored_file(fname)
        for old, new in rewrites.items():
            if old not in src:  # a new three.js release moved its imports: fail here, not in a browser
                raise RuntimeError(f"vendored three.js {fname} has no import {old}; update mvrecon.viewer._MODULES")
            src = src.replace(old, new)
        imports[name] = "data:text/javascript;charset=utf-8," + urllib.parse.quote(src, safe=_SAFE)
    # "<\/" is the same string in JSON and keeps "</script>" in the code from closing the element
    text = json.dumps({"imports": imports}).replace("</", "<\\/")
    return f'<script type="importmap">{text}</script>\n'


_SCRIPT = """
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/GLTFLoader.js';
import { OrbitControls } from 'three/addons/OrbitControls.js';
const el = document.getElementById(%(id)s);
const fail = (e) => {
  el.dataset.status = 'error'; el.dataset.error = String(e && e.message || e);
  el.textContent = '3D view unavailable: ' + el.dataset.error;
};
try {
  const renderer = new THREE.WebGLRenderer({antialias: true, alpha: true, preserveDrawingBuffer: true});
  // transparent background: the canvas alpha is the object's mask, the page shows through
  renderer.setClearColor(0x000000, 0);
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const size = () => [Math.max(el.clientWidth, 64), %(height)d];
  renderer.setSize(...size());
  el.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.add(new THREE.HemisphereLight(%(sky)s, %(ground)s, %(intensity)s));
  const camera = new THREE.PerspectiveCamera(35, size()[0] / size()[1], 0.01, 100);
  const controls = new OrbitControls(camera, renderer.domElement);
  const render = () => renderer.render(scene, camera);
  controls.addEventListener('change', render);
  window.addEventListener('resize', () => {
    const [w, h] = size(); renderer.setSize(w, h); camera.aspect = w / h; camera.updateProjectionMatrix(); render();
  });
  const glb = Uint8Array.from(atob(document.getElementById(%(id)s + '-glb').textContent.trim()), c => c.charCodeAt(0));
  new GLTFLoader().parse(glb.buffer, '', (gltf) => {
    scene.add(gltf.scene);
    const sphere = new THREE.Box3().setFromObject(gltf.scene).getBoundingSphere(new THREE.Sphere());
    const dist = 1.05 * sphere.radius / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2));
    // Y-up files: look from the front right, a little above
    camera.position.copy(sphere.center).addScaledVector(new THREE.Vector3(0.8, 0.6, 1.3).normalize(), dist);
    camera.near = dist / 100; camera.far = dist * 10; camera.updateProjectionMatrix();
    controls.target.copy(sphere.center); controls.update();
    render();
    const gl = renderer.getContext(), w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
    const px = new Uint8Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
    let n = 0, r = 0, g = 0, b = 0;
    for (let i = 0; i < px.length; i += 4) {
      if (px[i + 3] === 255) { n++; r += px[i]; g += px[i + 1]; b += px[i + 2]; }
    }
    el.dataset.objectPixels = n;
    el.dataset.meanRgb = n ? [r / n, g / n, b / n].map(v => v.toFixed(2)).join(' ') : '';
    el.dataset.status = 'rendered';
  }, fail);
} catch (e) { fail(e); }
"""


def _hex(rgb) -> str:
    """A three.js colour literal from an (r, g, b) triple in [0, 1] (sRGB) or a '#rrggbb' string."""
    if isinstance(rgb, str):
        return "0x" + rgb.lstrip("#")
    return "0x" + "".join(f"{round(255 * min(max(float(c), 0.0), 1.0)):02x}" for c in rgb)


def viewer_html(
    glb: bytes,
    *,
    height: int = 480,
    include_library: bool = True,
    element_id: str | None = None,
    sky=(1.0, 1.0, 1.0),
    ground=(0.7, 0.7, 0.7),
    intensity: float = math.pi,
) -> str:
    """An HTML snippet that shows a GLB in an interactive 3D view (drag to orbit, wheel to zoom).

    Parameters
    ----------
    glb : bytes
        A binary glTF, e.g. ``Path("mesh.glb").read_bytes()`` (Y-up, as :func:`mvrecon.save_mesh`
        writes it); embedded as base64.
    height : int
        Height of the view in CSS pixels; the width follows the containing element.
    include_library : bool
        Include the three.js import map (about 1 MB). Give it to the first viewer of a page only;
        later viewers on the same page use it.
    element_id : str, optional
        The id of the viewer's ``<div>`` (unique per page; default ``mvrecon-viewer-<n>``).
    sky, ground : (3,) floats in [0, 1] or '#rrggbb'
        sRGB colours of the hemisphere light from above (+Y) and from below. The default grey
        from below darkens downward-facing sides a little (shape cues) and keeps the colours:
        the dimple box's mean rendered colour is 0.83 of its mean vertex colour (0.95 with a
        white ``ground``).
    intensity : float
        The hemisphere light's intensity. three.js divides the diffuse reflection by pi, so pi
        with white sky and ground shows a non-metallic surface at its own colour from every side.

    Returns
    -------
    str
        ``<script type="importmap">`` (unless ``include_library`` is false), a ``<div>`` holding the
        canvas and the data, and the module script that renders it.
    """
    vid = element_id or f"mvrecon-viewer-{next(_ids)}"
    params = {
        "id": json.dumps(vid),
        "height": int(height),
        "sky": _hex(sky),
        "ground": _hex(ground),
        "intensity": repr(float(intensity)),
    }
    data = base64.b64encode(bytes(glb)).decode()
    return (
        (library_html() if include_library else "")
        + f'<div id="{html.escape(vid)}" class="mvrecon-viewer" style="width:100%;height:{int(height)}px"></div>\n'
        + f'<script type="application/octet-stream" id="{html.escape(vid)}-glb">{data}</script>\n'
        + f'<script type="module">{_SCRIPT % params}</script>\n'
    )


def viewer_page(glb: bytes, *, title: str = "mvrecon mesh", **options) -> str:
    """A complete HTML page holding one :func:`viewer_html` (options as there)."""
    return (
        f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>{html.escape(title)}</title></head>\n'
        f'<body style="margin:0;background:#f4f4f4">\n{viewer_html(glb, **options)}</body></html>\n'
    )
