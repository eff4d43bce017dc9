"""Camera rigs for synthetic scenes: turntable rings, a forward-facing line, a rectified pair."""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..errors import InputError


def turntable(
    views: int = 24,
    radius: float = 3.0,
    elevation: float = 30.0,
    *,
    second_ring_views: int = 0,
    second_ring_elevation: float = 60.0,
    target=(0.0, 0.0, 0.0),
    width: int = 320,
    height: int = 240,
    fov: float = 30.0,
    phase: float = 0.0,
) -> list[Camera]:
    """Cameras on a ring around the z axis (and an optional elevated second ring), looking at ``target``.

    Elevations in degrees above the ``z = target_z`` plane; azimuths evenly spaced.
    """
    if views < 1 or radius <= 0:
        raise InputError("turntable needs views >= 1 and radius > 0")
    cams = []
    target = np.asarray(target, float)
    for n, elev, ph in ((views, elevation, phase), (second_ring_views, second_ring_elevation, phase + 0.5)):
        e = np.radians(elev)
        for k in range(n):
            a = 2 * np.pi * (k + ph) / n
            eye = target + radius * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
            cams.append(Camera.look_at(eye, target, (0, 0, 1), width=width, height=height, fov_deg=fov))
    return cams


def line(
    views: int = 5,
    baseline: float = 0.1,
    distance: float = 3.0,
    *,
    ref: int | None = None,
    target=(0.0, 0.0, 0.0),
    direction=(0.0, -1.0, -0.3),
    width: int = 320,
    height: int = 240,
    fov: float = 30.0,
) -> list[Camera]:
    """A forward-facing line of identical cameras translated along their x axis (rectified, equal baselines).

    The reference camera (``ref``, default the middle one) sits ``distance`` from
    ``target`` along ``-direction``; camera ``k`` is ``(k - ref) * baseline`` along
    the rig's x axis, so the camera moves right with ``k``.
    """
    if views < 2 or baseline <= 0:
        raise InputError("a camera line needs views >= 2 and baseline > 0")
    ref = views // 2 if ref is None else ref
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    target = np.asarray(target, float)
    eye0 = target - distance * d
    c0 = Camera.look_at(eye0, target, (0, 0, 1), width=width, height=height, fov_deg=fov)
    x_axis = c0.R[0]
    return [Camera(c0.K, c0.R, -c0.R @ (eye0 + (k - ref) * baseline * x_axis), width, height) for k in range(views)]


def pair(baseline: float = 0.2, distance: float = 3.0, **kw) -> list[Camera]:
    """A rectified stereo pair: left camera first, the right one ``baseline`` to its right."""
    return line(2, baseline, distance, ref=0, **kw)


RIGS = {"turntable": turntable, "line": line, "pair": pair}


def make_rig(spec: dict) -> list[Camera]:
    """Cameras from a rig spec table ``{"kind": "turntable", ...}``."""
    spec = dict(spec)
    kind = spec.pop("kind", "turntable")
    if kind not in RIGS:
        raise InputError(f"unknown rig {kind!r}; choose one of {', '.join(RIGS)}")
    try:
        return RIGS[kind](**spec)
    except TypeError as e:
        raise InputError(f"rig {kind!r}: {e}") from None
