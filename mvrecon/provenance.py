"""Provenance: the ``run.json`` every command writes (command line, options, versions, timings, metrics)."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from .io.atomic import write_text
from .versions import versions


def command_line() -> list[str]:
    """The command as the user typed it (``mvrecon`` and the arguments of this process)."""
    return ["mvrecon", *sys.argv[1:]]


def _plain(value):
    """JSON-ready form of option values: dataclasses as dicts, paths as strings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: _plain(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def run_record(command: list[str] | None = None, options=None, **info) -> dict:
    """The content of a ``run.json``: command, options, versions (with the threads in use), and ``info``."""
    return {
        "command": list(command) if command is not None else command_line(),
        "options": _plain(options or {}),
        "versions": versions(),
        **_plain(info),
    }


def distributed_record(info: dict | None) -> dict:
    """run.json's ``distributed`` entry: the scheduler (None: in this process), its workers and how many
    tasks each ran, in total and per wave (:meth:`mvrecon.distributed.TaskLog.record`)."""
    info = dict(info or {})
    out = {"scheduler": info.pop("scheduler", None), "workers": info.pop("workers", [])}
    out["tasks_per_worker"] = info.pop("tasks_per_worker", {})
    out.update(info)
    return out


def write_run(path: str | Path, record: dict, overwrite: bool = True) -> Path:
    """Write ``record`` as JSON to ``path``, atomically."""
    return write_text(path, json.dumps(record, indent=1, default=float), overwrite=overwrite)


def sidecar(path: str | Path) -> Path:
    """The ``<file>.run.json`` written beside a single-file output."""
    path = Path(path)
    return path.with_name(path.name + ".run.json")
