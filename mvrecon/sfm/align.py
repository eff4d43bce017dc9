"""Comparing a recovered camera rig with a known one, up to a similarity (Umeyama 1991)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..errors import InputError


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The least-squares similarity ``dst ~ s R src + t`` (Umeyama, PAMI 1991).

    Parameters
    ----------
    src, dst : (N, 3) float
        Corresponding points, N >= 3 not all on a line.

    Returns
    -------
    s : float
        Scale.
    R : (3, 3) float
        Rotation (det +1).
    t : (3,) float
        Translation.
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise InputError(f"similarity needs two (N, 3) arrays with N >= 3 (got {src.shape} and {dst.shape})")
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    R, D, S = _nearest_rotation(b.T @ a / len(src))
    var = (a**2).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var) if var > 0 else 1.0
    return s, R, md - s * R @ ms


def _nearest_rotation(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rotation maximising ``trace(R^T M)``: ``U D V^T`` of ``M``'s SVD, ``D`` fixing det +1.

    Returns ``R``, ``D`` and the singular values (Umeyama's scale needs both).
    """
    U, S, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt, D, S


@dataclass
class RigErrors:
    """Errors of recovered cameras against reference ones after the best similarity.

    Attributes
    ----------
    center : (N,) float
        Distance between each aligned centre and its reference, reference units.
    rotation_deg : (N,) float
        Angle of each aligned rotation's difference from its reference, degrees.
    diameter : float
        Largest distance between two reference centres (the ring's diameter on a turntable).
    scale : float
        Scale of the similarity (reference units per model unit).
    """

    center: np.ndarray
    rotation_deg: np.ndarray
    diameter: float
    scale: float

    @property
    def max_center_fraction(self) -> float:
        """The largest centre error as a share of :attr:`diameter`."""
        return float(self.center.max() / self.diameter)


#: ``rig_errors(align=...)`` choices.
ALIGNMENTS = ("centers", "rotations", "joint")

#: ``align="joint"`` weighs a centre error of this share of the ring's diameter ...
JOINT_CENTER_UNIT = 0.01
#: ... as much as a rotation error of this many degrees.
JOINT_ROTATION_UNIT_DEG = 1.0


def rig_errors(recovered: list[Camera], reference: list[Camera], align: str = "centers") -> RigErrors:
    """Align ``recovered`` to ``reference`` by a similarity and measure what is left.

    A world point ``X`` of the recovered model is ``s R X + t`` in the reference frame, so a
    recovered world-to-camera rotation ``R_c`` becomes ``R_c R^T`` there.

    ``align="centers"``: the similarity of the camera centres (:func:`similarity`).
    ``align="rotations"``: ``R`` the rotation closest to the orientations' differences (the chordal
    L2 mean of ``R_ref^T R_c`` projected onto SO(3), Hartley et al., IJCV 2013), then ``s`` and ``t``
    the least-squares fit of the centres under that ``R``. On a ring the centres fix the ring's tilt
    poorly: a common camera-frame rotation (a principal point the images cannot observe) then moves
    into the centres' alignment.
    ``align="joint"``: the similarity minimising the sum of squared centre errors, in units of
    :data:`JOINT_CENTER_UNIT` of the diameter, plus squared rotation errors (the angle-axis vector of
    each difference), in units of :data:`JOINT_ROTATION_UNIT_DEG`: the best similarity for both at
    once (Levenberg-Marquardt from the centres' alignment).
    """
    if len(recovered) != len(reference):
        raise InputError(f"rig_errors: {len(recovered)} recovered cameras but {len(reference)} reference ones")
    if align not in ALIGNMENTS:
        raise InputError(f"rig_errors: align must be one of {', '.join(ALIGNMENTS)} (got {align!r})")
    src = np.array([c.center for c in recovered])
    dst = np.array([c.center for c in reference])
    s, R, t = similarity(src, dst)
    diam = float(max(np.linalg.norm(dst[:, None] - dst[None], axis=2).max(), 1e-12))
    if align == "rotations":
        R = _nearest_rotation(sum(b.R.T @ a.R for a, b in zip(recovered, reference, strict=True)))[0]
        a, b = src - src.mean(axis=0), dst - dst.mean(axis=0)
        s = float(np.sum(b * (a @ R.T)) / max(np.sum(a**2), 1e-300))
        t = dst.mean(axis=0) - s * R @ src.mean(axis=0)
    elif align == "joint":
        s, R, t = _joint(recovered, reference, src, dst, s, R, t, diam)
    err_c = np.linalg.norm((s * src @ R.T + t) - dst, axis=1)
    ang = []
    for a, b in zip(recovered, reference, strict=True):
        d = (a.R @ R.T) @ b.R.T
        ang.append(np.degrees(np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1))))
    return RigErrors(err_c, np.array(ang), diam, s)


def _joint(recovered, reference, src, dst, s, R, t, diam):
    """Refine the similarity ``(s, R, t)`` on centre and rotation residuals together (see rig_errors)."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    rc = np.array([c.R for c in recovered])
    rr = np.array([c.R for c in reference])
    cu, ru = JOINT_CENTER_UNIT * diam, np.radians(JOINT_ROTATION_UNIT_DEG)

    def residuals(p):
        Rp = Rotation.from_rotvec(p[:3]).as_matrix()
        sp = np.exp(p[3])
        ec = (sp * src @ Rp.T + p[4:] - dst) / cu
        er = Rotation.from_matrix(rc @ Rp.T @ rr.transpose(0, 2, 1)).as_rotvec() / ru
        return np.concatenate([ec.ravel(), er.ravel()])

    p0 = np.concatenate([Rotation.from_matrix(R).as_rotvec(), [np.log(max(s, 1e-300))], t])
    p = least_squares(residuals, p0, method="lm", xtol=1e-12, ftol=1e-12).x
    return float(np.exp(p[3])), Rotation.from_rotvec(p[:3]).as_matrix(), p[4:]
