"""``--scheduler``: a Dask cluster to run the depth and fusion tasks on.

``local:N``
    A :class:`distributed.LocalCluster` of ``N`` worker processes on this machine, one thread each.
``tcp://HOST:PORT``
    An existing ``dask scheduler`` (its workers started with ``dask worker tcp://HOST:PORT``).

Numba inside workers: each worker is a single-threaded process, so only one task calls numba's
parallel kernels at a time per process, which numba's default ``workqueue`` threading layer
requires (two threads entering it at once abort with "concurrent access"). The local cluster
also gives each worker one numba thread (``NUMBA_NUM_THREADS=1`` in the workers' environment):
N workers then use N cores, rather than N x cores threads competing for them. External workers
must be started with ``--nthreads 1`` (refused otherwise); set ``NUMBA_NUM_THREADS`` for them as
the machine's cores divided by its workers.
"""

from __future__ import annotations

import contextlib
import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..errors import InputError

if TYPE_CHECKING:  # distributed is imported only when a cluster is used
    from distributed import Client

#: What ``--scheduler`` accepts (for help texts and errors).
SCHEDULER_FORMS = "local:N (N worker processes here) or tcp://HOST:PORT (a running `dask scheduler`)"

#: Most local workers (a guard against typos such as local:1000).
MAX_LOCAL_WORKERS = 256

_TCP = re.compile(r"^tcp://(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


@dataclass(frozen=True)
class Scheduler:
    """A parsed ``--scheduler`` value: ``kind`` "local" with ``workers``, or "tcp" with ``address``."""

    kind: str
    workers: int | None = None
    address: str | None = None

    def __str__(self) -> str:
        return f"local:{self.workers}" if self.kind == "local" else str(self.address)


def parse_scheduler(text: str) -> Scheduler:
    """Parse ``local:N`` or ``tcp://HOST:PORT``; one-line :class:`InputError` naming the forms otherwise."""
    text = str(text).strip()
    if text.startswith("local:"):
        n = text[len("local:") :]
        if not n.isdigit() or not 1 <= int(n) <= MAX_LOCAL_WORKERS:
            raise InputError(f"--scheduler {text!r}: N in local:N must be a whole number from 1 to {MAX_LOCAL_WORKERS}")
        return Scheduler("local", workers=int(n))
    m = _TCP.match(text)
    if m:
        if not 1 <= int(m.group(2)) <= 65535:
            raise InputError(f"--scheduler {text!r}: port must be 1-65535")
        return Scheduler("tcp", address=text)
    raise InputError(f"--scheduler {text!r}: expected {SCHEDULER_FORMS}")


def check_workers(client: Client) -> dict[str, int]:
    """The workers' addresses and threads; refuses none, or a worker with more than one thread."""
    workers = {a: int(w.get("nthreads", 1)) for a, w in client.scheduler_info()["workers"].items()}
    if not workers:
        raise InputError(f"{client.scheduler.address}: the scheduler has no workers; start some with `dask worker`")
    many = [a for a, n in workers.items() if n > 1]
    if many:
        raise InputError(
            f"worker {many[0]} runs {workers[many[0]]} threads; start workers with `dask worker --nthreads 1` "
            "(numba's kernels allow one calling thread per process)"
        )
    return workers


@contextlib.contextmanager
def connect(scheduler: str | Scheduler | Client, *, timeout: float = 20.0) -> Iterator[Client]:
    """A :class:`distributed.Client` for ``scheduler`` (a string, a :class:`Scheduler` or a Client).

    A given Client is used as it is (and not closed); a local cluster is started and shut down here.
    """
    from distributed import Client

    if isinstance(scheduler, Client):
        check_workers(scheduler)
        yield scheduler
        return
    spec = scheduler if isinstance(scheduler, Scheduler) else parse_scheduler(scheduler)
    if spec.kind == "local":
        from distributed import LocalCluster

        with (
            LocalCluster(
                n_workers=spec.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
                env={"NUMBA_NUM_THREADS": "1"},
            ) as cluster,
            Client(cluster) as client,
        ):
            client.wait_for_workers(spec.workers, timeout=timeout * max(1, spec.workers // 4))
            check_workers(client)
            yield client
        return
    try:
        client = Client(spec.address, timeout=f"{timeout}s")
    except (OSError, TimeoutError) as e:
        raise InputError(
            f"--scheduler {spec.address}: cannot connect ({type(e).__name__}); start one with `dask scheduler`"
        ) from None
    try:
        try:
            client.wait_for_workers(1, timeout=timeout)
        except TimeoutError:
            raise InputError(f"--scheduler {spec.address}: no worker joined in {timeout:.0f} s") from None
        check_workers(client)
        yield client
    finally:
        client.close()
