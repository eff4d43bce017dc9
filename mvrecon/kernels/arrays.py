"""Array arguments in the one form each kernel is compiled for.

Numba compiles one specialisation per combination of argument types, and a read-only array, a
writable one and an F-ordered one of the same dtype are three types. Each specialisation costs
seconds of compilation in a process without a cache (a fresh install, every CI run), and images
and cached depth maps are read-only (:class:`mvrecon.dataset.View`, :class:`mvrecon.mvs.DepthMaps`)
while computed ones are not. The arrays a kernel only reads therefore go through :func:`read_only`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import DTypeLike

__all__ = ["read_only"]


def read_only(a, dtype: DTypeLike = None) -> np.ndarray:
    """``a`` as a C-contiguous, read-only array of ``dtype`` (its own dtype when None).

    No copy when ``a`` already has that dtype and layout: a writable array is wrapped in a
    read-only view, so the caller keeps write access to its own array.
    """
    out = np.ascontiguousarray(a, dtype)
    if out.flags.writeable:
        out = out.view()
        out.setflags(write=False)
    return out
