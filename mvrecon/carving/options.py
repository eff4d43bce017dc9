"""Options of the three carving methods, validated in one place.

:class:`CarveOptions` is shared by the Python API (:func:`mvrecon.carving.carve`), the
``mvrecon carve`` command line and ``--config`` files (the same field names). Every
field except ``resolution`` defaults to ``None``, meaning "the method's own default",
so that an option can be told apart from one the user set.

Which option applies to which method (:data:`OPTION_METHODS`):

=============  ==========  ==============  =============
option         silhouette  voxel-coloring  space-carving
=============  ==========  ==============  =============
resolution     yes         yes             yes
min_views      yes         yes             yes
measure        --          yes             yes
threshold      --          yes             yes
agree          --          yes             yes
max_angle      --          yes             yes
use_hull       --          yes             yes
subset         --          yes             --
max_rounds     --          --              yes
=============  ==========  ==============  =============

Rule for options a method does not use: :func:`~mvrecon.carving.carve` refuses them
(:class:`~mvrecon.errors.InputError` naming the option and the methods that use it)
when they are set, i.e. not ``None``. A threshold given to the visual hull is a mistake
in the call, not something to ignore silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from ..errors import InputError
from .photo import MEASURES

#: The carving methods by their command-line names.
CARVE_METHODS = ("silhouette", "voxel-coloring", "space-carving")

_PHOTO = ("voxel-coloring", "space-carving")

#: Methods that use each option of :class:`CarveOptions`.
OPTION_METHODS: dict[str, tuple[str, ...]] = {
    "resolution": CARVE_METHODS,
    "min_views": CARVE_METHODS,
    "measure": _PHOTO,
    "threshold": _PHOTO,
    "agree": _PHOTO,
    "max_angle": _PHOTO,
    "use_hull": _PHOTO,
    "subset": ("voxel-coloring",),
    "max_rounds": ("space-carving",),
}


def _need(ok: bool, name: str, accepted: str, value) -> None:
    if not ok:
        raise InputError(f"carving option {name} must be {accepted} (got {value!r})")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(kw_only=True)
class CarveOptions:
    """User-facing options of visual hull, voxel coloring and space carving.

    Parameters
    ----------
    resolution : int
        Voxels along the longest side of the box (>= 2).
    min_views : int, optional
        Silhouette: fewest reliable masks accepted (default 2). Photo methods: views with
        usable footprint pixels needed before a voxel may be carved (defaults in
        :func:`~mvrecon.carving.voxel_coloring` and :func:`~mvrecon.carving.space_carving`).
    measure : {"robust", "between", "std"}, optional
        Photo-consistency measure (see :mod:`mvrecon.carving.photo`); default ``"robust"``.
    threshold : float, optional
        Photo-consistency threshold (colour values in [0, 1], > 0); default per method.
    agree : float, optional
        Share of the views in (0, 1] that must agree for the ``"robust"`` measure.
    max_angle : float, optional
        Views seeing a surface voxel farther than this from its outward normal are not
        used (degrees, in (0, 180]).
    use_hull : bool, optional
        Start from the visual hull (default: when at least two reliable masks exist).
    subset : bool, optional
        Voxel coloring: when no plane separates all cameras from the volume, use the
        largest subset that one plane separates (default True) instead of refusing.
    max_rounds : int, optional
        Space carving: upper bound on rounds of six sweeps (>= 1; default 2 from the visual hull, 10 from the box).
    """

    resolution: int = 128
    min_views: int | None = None
    measure: str | None = None
    threshold: float | None = None
    agree: float | None = None
    max_angle: float | None = None
    use_hull: bool | None = None
    subset: bool | None = None
    max_rounds: int | None = None

    def __post_init__(self) -> None:
        _need(_is_int(self.resolution) and self.resolution >= 2, "resolution", "an integer >= 2", self.resolution)
        for name in ("min_views", "max_rounds"):
            v = getattr(self, name)
            _need(v is None or (_is_int(v) and v >= 1), name, "an integer >= 1", v)
        m = self.measure
        _need(m is None or m in MEASURES, "measure", f"one of {', '.join(MEASURES)}", m)
        t = self.threshold
        _need(t is None or (_is_num(t) and t > 0), "threshold", "a number > 0 (colour values in [0, 1])", t)
        a = self.agree
        _need(a is None or (_is_num(a) and 0 < a <= 1), "agree", "a number in (0, 1]", a)
        g = self.max_angle
        _need(g is None or (_is_num(g) and 0 < g <= 180), "max_angle", "a number of degrees in (0, 180]", g)
        for name in ("use_hull", "subset"):
            v = getattr(self, name)
            _need(v is None or isinstance(v, bool), name, "true or false", v)

    @classmethod
    def validate_arguments(cls, arguments: dict) -> CarveOptions:
        """Validate the option-named entries of a method function's arguments (``locals()`` on entry)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in arguments.items() if k in names})

    def kwargs_for(self, method: str) -> dict:
        """Keyword arguments of the method's function: the options set (not None) except ``resolution``.

        Raises
        ------
        InputError
            For an unknown method, or an option set that the method does not use.
        """
        check_method(method)
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "resolution" or v is None:
                continue
            if method not in OPTION_METHODS[f.name]:
                users = " and ".join(OPTION_METHODS[f.name])
                raise InputError(f"carving option {f.name} does not apply to {method}; only {users} use it")
            out[f.name] = v
        return out


def check_method(method: str) -> None:
    """Refuse a method name that is not one of :data:`CARVE_METHODS` (one-line InputError)."""
    if method not in CARVE_METHODS:
        raise InputError(f"unknown carving method {method!r}; choose one of {', '.join(CARVE_METHODS)}")
