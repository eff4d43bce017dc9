"""The package version and the versions of what it runs on (recorded in run.json and depth.json)."""

from __future__ import annotations

import platform
import sys

__version__ = "0.1.0"


def versions(threads: int | None = None) -> dict:
    """Versions of Python, mvrecon and its main dependencies, and the worker threads in use.

    Parameters
    ----------
    threads : int, optional
        Threads the run used; default: numba's current thread count.
    """
    import numba
    import numpy as np
    import open3d
    import skimage
    import trimesh

    return {
        "mvrecon": __version__,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "numba": numba.__version__,
        "scikit-image": skimage.__version__,
        "trimesh": trimesh.__version__,
        "open3d": open3d.__version__,
        "platform": platform.platform(),
        "threads": int(threads if threads is not None else numba.get_num_threads()),
    }
