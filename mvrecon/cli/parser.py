"""The argument parser and the argument types, groups and config handling every command shares."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from ..errors import InputError

#: Choices of ``--up`` (GLB up axis).
UP_CHOICES = ("auto", "z", "y", "keep")


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the contract: one line on stderr, exit status 2).

    Epilogs (the examples) keep their line breaks in every command's help.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def positive_int(s: str) -> int:
    """argparse type: an integer > 0."""
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {v}")
    return v


def positive_float(s: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}") from None
    if not 0 < v < float("inf"):
        raise argparse.ArgumentTypeError(f"must be positive, got {v}")
    return v


def scheduler_type(s: str):
    """argparse type: ``local:N`` or ``tcp://HOST:PORT`` (:func:`mvrecon.distributed.parse_scheduler`)."""
    from ..distributed.scheduler import parse_scheduler

    try:
        return parse_scheduler(s)
    except InputError as e:
        why = str(e).removeprefix(f"--scheduler {s.strip()!r}: ")
        raise argparse.ArgumentTypeError(f"{why} (got {s!r})") from None


def scheduler_args(p: argparse.ArgumentParser) -> None:
    """``--scheduler``: run the command's depth and fusion stages as Dask tasks."""
    p.add_argument(
        "--scheduler",
        type=scheduler_type,
        metavar="local:N|tcp://HOST:PORT",
        help="run on Dask: N local worker processes, or a running `dask scheduler` (default: in this process)",
    )


def cluster(args: argparse.Namespace):
    """Context: a Dask client for ``--scheduler`` (None without it)."""
    if getattr(args, "scheduler", None) is None:
        return contextlib.nullcontext(None)
    from ..distributed import connect

    return connect(args.scheduler)


def print_distributed(info: dict) -> None:
    """One line: the scheduler, its workers and the tasks each ran (nothing in-process)."""
    if not info or not info.get("scheduler"):
        if info and info.get("note"):
            print(f"scheduler: not used ({info['note']})")
        return
    counts = ", ".join(f"{w.rsplit(':', 1)[-1]}: {n}" for w, n in info.get("tasks_per_worker", {}).items())
    print(f"scheduler {info['scheduler']}: {len(info.get('workers', []))} workers, tasks per worker (port: n) {counts}")


#: the dataset positional's help
DATASET_HELP = "dataset folder (Middlebury, NeRF, COLMAP, 7-Scenes RGB-D, native scene.json)"


def dataset_args(p: argparse.ArgumentParser, help: str = DATASET_HELP) -> None:
    """The dataset positional and the options of every command that reads a dataset."""
    p.add_argument("dataset", help=help)
    p.add_argument("--masks", metavar="DIR", help="folder of masks named like the images (any format)")
    p.add_argument(
        "--mask-threshold",
        type=float,
        metavar="T",
        help="Middlebury folders without masks: the threshold recipe's luminance cut (default: the one the "
        "folder's README.txt states, else 0.19, the dino's; lower it for objects with faces darker than "
        "that on a black background)",
    )
    p.add_argument(
        "--bbox",
        nargs=6,
        type=float,
        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
        help="working volume (overrides the dataset's or the estimate)",
    )


def common_args(p: argparse.ArgumentParser) -> None:
    """Options every command has."""
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--threads", type=positive_int, metavar="N", help="worker threads (default NUMBA_NUM_THREADS)")
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE.toml",
        help="options from a TOML file (same names as the flags); flags given here win",
    )


def output_args(p: argparse.ArgumentParser, what: str, *, required: bool = True) -> None:
    """``-o/--output`` and ``--overwrite``."""
    p.add_argument("-o", "--output", required=required, type=Path, help=what)
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def mesh_args(p: argparse.ArgumentParser) -> None:
    """Options of the commands that write meshes."""
    p.add_argument("--up", default="auto", choices=UP_CHOICES, help="GLB up axis (default auto: from the cameras)")
    p.add_argument("--recenter", action="store_true", help="GLB: move the mesh centre to the origin")
    p.add_argument("--decimate", type=positive_int, metavar="FACES", help="simplify to about this many faces")


@contextlib.contextmanager
def command(
    sub,
    name: str,
    help: str,
    func,
    *,
    epilog: str | None = None,
    dataset: bool | str = False,
    mesh: bool = False,
):
    """Add sub-command ``name``: yields its parser for the command's own options, then adds the shared ones.

    ``dataset`` adds the dataset positional with ``--masks``/``--bbox`` first (a string: the positional's
    help instead of :data:`DATASET_HELP`); ``mesh`` the mesh-writing
    options (``--up``, ``--recenter``, ``--decimate``); every command gets ``--debug``, ``--quiet``,
    ``--threads`` and ``--config``.
    """
    s = sub.add_parser(name, help=help, epilog=epilog)
    if dataset:
        dataset_args(s, dataset if isinstance(dataset, str) else DATASET_HELP)
    yield s
    if mesh:
        mesh_args(s)
    common_args(s)
    s.set_defaults(func=func)


def parse_set(items: list[str] | None) -> dict:
    """``--set KEY=VALUE`` overrides as a dict (values parsed as TOML, else kept as strings)."""
    import tomllib

    out = {}
    for item in items or []:
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set {item!r}: expected KEY=VALUE, e.g. rig.views=12")
        try:
            out[key] = tomllib.loads(f"v = {val}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = val
    return out


def _parsers(parser: argparse.ArgumentParser):
    yield parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                yield from _parsers(sub)


def explicit_options(parser: argparse.ArgumentParser, argv: list[str]) -> set[str]:
    """Destinations of the options the user typed (whatever their value), by a second parse without defaults."""
    saved = []
    for p in _parsers(parser):
        for a in p._actions:
            if a.dest not in (argparse.SUPPRESS, "help") and a.default is not argparse.SUPPRESS:
                saved.append((a, a.default))
                a.default = argparse.SUPPRESS
    try:
        given = parser.parse_args(argv)
    finally:
        for a, d in saved:
            a.default = d
    return set(vars(given))


def apply_config(parser: argparse.ArgumentParser, args: argparse.Namespace, typed: set[str]) -> None:
    """Fill options from ``args.config`` (TOML, keys as the long flags) unless typed on the command line.

    A ``[command]`` table applies to that command only; other top-level keys to any command.
    Values are checked with the flag's own type and choices.
    """
    import tomllib

    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[args.command]
    try:
        cfg = tomllib.loads(Path(args.config).read_text())
    except FileNotFoundError:
        raise InputError(f"--config {args.config}: file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"--config {args.config}: invalid TOML ({e})") from None
    cfg = cfg.get(args.command, cfg) if isinstance(cfg.get(args.command), dict) else cfg
    actions = {a.dest: a for a in sub._actions}
    for key, val in cfg.items():
        if isinstance(val, dict):
            continue
        dest = key.replace("-", "_")
        if dest not in actions or dest in ("config", "func", "help"):
            raise InputError(f"--config {args.config}: unknown option {key!r} for `mvrecon {args.command}`")
        if dest in typed:
            continue
        a = actions[dest]
        if a.type is not None and not isinstance(val, list | bool):
            try:
                val = a.type(str(val))
            except (TypeError, ValueError, argparse.ArgumentTypeError) as e:
                raise InputError(f"--config {args.config}: {key} = {val!r}: {e}") from None
        if a.choices is not None and val not in a.choices:
            raise InputError(f"--config {args.config}: {key} must be one of {', '.join(map(str, a.choices))}")
        setattr(args, dest, val)


def refuse_unused(args: argparse.Namespace, typed: set[str], users: dict[str, tuple[str, ...]], method: str) -> None:
    """Refuse options typed on the command line that ``method`` does not use.

    ``users`` maps an option's destination to the methods that use it. The rule everywhere: an
    option typed for a method that would ignore it is an error naming the methods that use it
    (a ``--config`` file may hold options for several methods; those apply where they can).
    """
    for dest, methods in users.items():
        if dest in typed and method not in methods:
            flag = "--" + dest.replace("_", "-")
            raise InputError(f"{flag} does not apply to method {method}; only {', '.join(methods)} use it")


def load_dataset(args: argparse.Namespace):
    """The dataset named by the common dataset options."""
    from ..io import detect_format, load

    bbox = None if args.bbox is None else (args.bbox[:3], args.bbox[3:])
    options = {}
    threshold = getattr(args, "mask_threshold", None)
    # typed on the command line it must take effect; from a --config file it applies where it can
    typed = threshold is not None and "mask_threshold" in getattr(args, "typed", {"mask_threshold"})
    if threshold is not None:
        fmt = detect_format(args.dataset)
        if fmt != "middlebury" and typed:
            raise InputError(
                f"--mask-threshold: {args.dataset} is a {fmt} dataset; the threshold recipe is for Middlebury "
                "folders (give --masks DIR instead)"
            )
        if args.masks is not None and typed:
            raise InputError("--mask-threshold and --masks: masks from a folder use no threshold; give one of them")
        if fmt == "middlebury" and args.masks is None:
            options["mask_threshold"] = threshold
    ds = load(args.dataset, masks=args.masks, bbox=bbox, **options)
    if typed and "mask_threshold" in options and not ds.mask_source.startswith("threshold recipe"):
        import warnings

        warnings.warn(
            f"--mask-threshold: {args.dataset} has its own masks ({ds.mask_source}); the threshold recipe is not used",
            stacklevel=2,
        )
    return ds
