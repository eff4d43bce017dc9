"""The ``mvrecon`` command line: one module per command group over the shared :mod:`.parser`.

Every command: ``--help``; progress bars on long steps (``--quiet`` hides them); on bad input
one line on stderr naming the input and what to do, exit status 2, no traceback unless
``--debug``; Ctrl-C leaves no partial output and exits 130 (one that lands after the outputs are
published leaves them complete; once the command has returned, Ctrl-C is ignored while the process
exits).
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import warnings


def _interrupted_at_start(signum, frame):
    # Nothing is written before the imports finish: leave at once, with the contract's one line.
    os.write(2, b"mvrecon: interrupted; no partial output was left\n")
    os._exit(130)


# Ctrl-C while numba, Open3D and the kernels load (a few seconds) exits 130 without a traceback;
# once they have loaded the importer's handler is back, and main() installs one that raises
# KeyboardInterrupt, so that interrupted writes clean up after themselves.
_SIGINT_BEFORE_IMPORT = signal.signal(signal.SIGINT, _interrupted_at_start)
if "--quiet" in sys.argv[1:]:
    # tqdm reads TQDM_DISABLE when it is first imported, which the imports below do: set it first,
    # so that every bar (the library's included) stays hidden. Each command also passes progress=False.
    os.environ["TQDM_DISABLE"] = "1"

# Open3D loads here, under the handler above, and not where it is first used: a Ctrl-C during its
# initialisation surfaces as an ImportError with a traceback, not as a KeyboardInterrupt.
import open3d  # noqa: E402, F401

from ..errors import InputError, MvreconError  # noqa: E402
from ..versions import __version__  # noqa: E402
from . import datasets, photos, reconstruction, stereo  # noqa: E402
from .parser import Parser, apply_config, explicit_options  # noqa: E402

# Imported as a library (build_parser, main called in process), this module leaves Ctrl-C as it found it.
signal.signal(signal.SIGINT, signal.default_int_handler if _SIGINT_BEFORE_IMPORT is None else _SIGINT_BEFORE_IMPORT)


def build_parser() -> Parser:
    """The ``mvrecon`` parser with every command."""
    p = Parser(
        prog="mvrecon", description="Multi-view volumetric 3D reconstruction from calibrated images or plain photos."
    )
    p.add_argument("--version", action="version", version=f"mvrecon {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    datasets.register(sub)
    reconstruction.register(sub)
    stereo.register(sub)
    photos.register(sub)
    return p


def _set_threads(args) -> None:
    import numba

    if not 1 <= args.threads <= numba.config.NUMBA_NUM_THREADS:
        raise InputError(
            f"--threads must be between 1 and {numba.config.NUMBA_NUM_THREADS} (see mvrecon {args.command} --help)"
        )
    numba.set_num_threads(args.threads)


def _quiet_warnings() -> None:
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    warnings.filterwarnings("ignore", category=RuntimeWarning, module="trimesh")
    warnings.formatwarning = lambda msg, cat, *a, **k: f"mvrecon: warning: {msg}\n"


def main(argv: list[str] | None = None) -> int:
    """Run one ``mvrecon`` command; returns the exit status (0, 2 for bad input, 130 when interrupted).

    As the process's entry (``argv`` None) a Ctrl-C that comes after the command has finished is
    ignored: the outputs are complete, and an interrupt during the interpreter's shutdown would
    otherwise end the process by the signal, with no message. An interrupted command leaves by
    ``os._exit(130)`` once its clean-up has run (its temporary folders removed), so that no
    destructor prints at shutdown. Called with ``argv``, it puts back the SIGINT handler it found
    (Python's default when that one was set outside Python).
    """
    _INTERRUPTED.clear()
    previous_sigint, previous_hook = signal.getsignal(signal.SIGINT), sys.unraisablehook
    entry = argv is None
    try:
        try:
            _RUNNING[:] = [object()]  # this command's token
            sys.unraisablehook = _unraisable
            signal.signal(signal.SIGINT, _on_sigint)
            return _main(sys.argv[1:] if entry else list(argv))
        except KeyboardInterrupt:  # in the command, or while the parser is built
            _RUNNING.clear()  # first: from here on a Ctrl-C, or one re-delivered, does not raise
        except Exception:
            _RUNNING.clear()
            if not _INTERRUPTED:
                raise
            # an interrupt that a C callback swallowed (numba's cache writer) left a library half built
        # Out of the handler the traceback has gone with the frames it held, and with them the temporary
        # folders only they referenced (a depth result's scratch maps); collect those held in reference
        # cycles too, before os._exit skips the interpreter's own clean-up.
        gc.collect()
        return _interrupted(entry)
    finally:
        _RUNNING.clear()
        with _LOCK:  # a re-delivery already sent lands in _on_sigint, which ignores it, not in the caller's handler
            pass
        sys.unraisablehook = previous_hook
        if entry:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        else:
            signal.signal(signal.SIGINT, signal.default_int_handler if previous_sigint is None else previous_sigint)


def _interrupted(entry: bool) -> int:
    print("mvrecon: interrupted; no partial output was left", file=sys.stderr)
    if entry:
        # The command's clean-up has run. An interrupt during numba's compilation can leave llvmlite
        # objects half built, whose destructors print tracebacks when the interpreter shuts down:
        # leave without that shutdown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return 130


#: Set once a Ctrl-C arrived during the command (whether or not its KeyboardInterrupt got through).
_INTERRUPTED: list[bool] = []
#: The running command's token (a re-delivered interrupt must not reach whatever runs after it).
_RUNNING: list[object] = []
#: Held by :func:`_interrupt_again` (on a timer thread) from its check of ``_RUNNING`` to its signal.
_LOCK = threading.Lock()


def _on_sigint(signum, frame) -> None:
    if not _RUNNING:  # the command is over: its outputs are complete, or its clean-up is running
        return
    if _INTERRUPTED and sys.exc_info()[1] is not None:
        return  # a second Ctrl-C while the first one unwinds: let the clean-up it runs finish
    _INTERRUPTED.append(True)
    raise KeyboardInterrupt


def _unraisable(unraisable) -> None:
    """A KeyboardInterrupt raised inside a C callback (numba's object-cache hook, a ctypes function)
    cannot propagate and would be printed with a traceback and lost: note it and deliver the signal
    again a moment later, when the callback has returned."""
    if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
        _INTERRUPTED.append(True)
        timer = threading.Timer(0.05, _interrupt_again, (next(iter(_RUNNING), None),))
        timer.daemon = True
        timer.start()
        return
    if _INTERRUPTED:  # a destructor of what the interrupt left half built (llvmlite's): not news
        return
    sys.__unraisablehook__(unraisable)


def _interrupt_again(token) -> None:
    with _LOCK:  # checked and sent before main() passes its barrier
        if token is not None and token in _RUNNING:
            os.kill(os.getpid(), signal.SIGINT)


def _main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    args.typed = explicit_options(parser, argv)
    debug = getattr(args, "debug", False)
    try:
        if getattr(args, "config", None) is not None:
            apply_config(parser, args, args.typed)
        if getattr(args, "quiet", False):
            os.environ["TQDM_DISABLE"] = "1"
        if getattr(args, "threads", None) is not None:
            _set_threads(args)
        if not debug:
            _quiet_warnings()
        return int(args.func(args) or 0)
    except MvreconError as e:
        if debug:
            raise
        if _INTERRUPTED:
            raise KeyboardInterrupt from None
        print(f"mvrecon {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # unreadable inputs, unwritable outputs, a full disk
        if debug:
            raise
        if _INTERRUPTED:
            raise KeyboardInterrupt from None
        where = f"{e.filename}: " if e.filename else ""
        print(f"mvrecon {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2


__all__ = ["build_parser", "main"]
