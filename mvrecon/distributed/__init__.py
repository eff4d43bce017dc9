"""Scale-out on Dask: the depth and fusion stages as tasks on a cluster (``--scheduler``, ``client=``).

- :func:`connect`: ``local:N`` (a LocalCluster of N single-threaded worker processes, one numba
  thread each) or ``tcp://HOST:PORT`` (a running ``dask scheduler``), or a given Client.
- :func:`sweep_depths`, :func:`patchmatch_depths`: one task per view, maps written to a depth folder.
- :func:`fuse`: per-view filter tasks, then per-chunk TSDF tasks, merged seam-free.
- :class:`TaskLog`: which worker ran how many tasks (run.json).

Workers share the file system with the main process: tasks read the dataset's images and the depth
maps from it and write their outputs there atomically; only small summaries and mesh pieces travel
through the scheduler.
"""

from .scheduler import SCHEDULER_FORMS, Scheduler, check_workers, connect, parse_scheduler
from .stages import TaskLog, fuse, new_log, patchmatch_depths, sweep_depths

__all__ = [
    "SCHEDULER_FORMS",
    "Scheduler",
    "TaskLog",
    "check_workers",
    "connect",
    "fuse",
    "new_log",
    "parse_scheduler",
    "patchmatch_depths",
    "sweep_depths",
]
