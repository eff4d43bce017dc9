"""Faults during a run: a disk that fills up at the N-th write, Ctrl-C and SIGKILL at several points.

After each fault no final output exists half-written, no temporary file is left (except after
SIGKILL, which no process can clean up after: those ``.part`` names are then ignored), and the
same command succeeds afterwards without ``--overwrite``. Also: the same command at one and at
two threads writes byte-identical meshes, depth maps and disparities.
"""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import render_scene
from PIL import Image

from mvrecon.cli import main

CLI = [sys.executable, "-m", "mvrecon.cli"]
SCENE = {"rig.views": 6, "rig.second_ring_views": 2, "rig.width": 64, "rig.height": 48, "object.mesh_spacing": 0.03}


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("faults")
    render_scene(d / "scene", SCENE)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (40, 64, 3), dtype=np.uint8)
    Image.fromarray(left).save(d / "l.png")
    Image.fromarray(np.roll(left, -4, axis=1)).save(d / "r.png")
    (d / "calib.txt").write_text("cam0=[100 0 32; 0 100 20; 0 0 1]\ndoffs=0\nbaseline=50\n")
    return d


class _FullDisk:
    """Makes the ``n``-th open for writing below ``under`` fail with ENOSPC (or another errno).

    Only opens below ``under`` count: the outputs, not numba's cache or other libraries' files.
    """

    def __init__(self, n: int, under: Path, code: int = errno.ENOSPC) -> None:
        self.n, self.under, self.code, self.count = n, str(under), code, 0
        self.real_open, self.real_os_open = builtins.open, os.open

    def _hit(self, name) -> None:
        if not isinstance(name, str | os.PathLike) or not os.fspath(name).startswith(self.under):
            return
        self.count += 1
        if self.count == self.n:
            raise OSError(self.code, os.strerror(self.code), str(name))

    def open(self, file, mode="r", *args, **kwargs):
        if any(c in mode for c in "wax+"):
            self._hit(file)
        return self.real_open(file, mode, *args, **kwargs)

    def os_open(self, path, flags, *args, **kwargs):
        if flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            self._hit(path)
        return self.real_os_open(path, flags, *args, **kwargs)


def _commands(d: Path, out: Path) -> dict[str, list[str]]:
    scene = str(d / "scene")
    return {
        "carve": ["carve", scene, "--resolution", "12", "-o", str(out / "m.obj"), "--voxels", str(out / "v.npz")],
        "stereo": [
            "stereo",
            str(d / "l.png"),
            str(d / "r.png"),
            "--max-disp",
            "8",
            "--calib",
            str(d / "calib.txt"),
            "-o",
            str(out / "d.pfm"),
            "--depth",
            str(out / "z.pfm"),
            "--points",
            str(out / "p.ply"),
        ],
        "depth": ["depth", scene, "--planes", "8", "-o", str(out / "depth")],
        "patchmatch": ["depth", scene, "--method", "patchmatch", "--iterations", "1", "-o", str(out / "pm")],
        "reconstruct": ["reconstruct", scene, "--method", "silhouette", "--resolution", "12", "-o", str(out / "r")],
    }


@pytest.mark.parametrize("name", ["carve", "stereo", "depth", "reconstruct"])
def test_full_disk_at_every_write_leaves_nothing_and_the_rerun_succeeds(data, tmp_path, monkeypatch, capsys, name):
    out = tmp_path / "out"
    argv = [*_commands(data, out)[name], "--quiet"]
    for n in range(1, 60):
        fault = _FullDisk(n, out)
        with monkeypatch.context() as m:
            m.setattr(builtins, "open", fault.open)
            m.setattr(io, "open", fault.open)
            m.setattr(os, "open", fault.os_open)
            rc = main(argv)
        err = capsys.readouterr().err
        if fault.count < n:  # the command made fewer writes than n: it ran to the end unhurt
            assert rc == 0, err
            break
        assert rc == 2, (n, err)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and "No space left on device" in lines[0], (n, err)
        left = sorted(p.name for p in out.rglob("*")) if out.exists() else []
        assert left == [], f"write {n} failed, yet these remain: {left}"
    else:
        pytest.fail("the command never finished")
    assert n > 2, "the command should write several files"
    assert main(argv) == 2  # outputs now exist: refused without --overwrite
    capsys.readouterr()


def test_unwritable_output_folder_is_one_line(data, tmp_path, monkeypatch, capsys):
    # root ignores permission bits, so the refusal is injected as the OS would raise it
    fault = _FullDisk(1, tmp_path, errno.EACCES)
    monkeypatch.setattr(os, "open", fault.os_open)
    rc = main(["carve", str(data / "scene"), "--resolution", "12", "-o", str(tmp_path / "ro" / "m.ply"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "Permission denied" in err[0]


def _signal_at(argv: list[str], sig: int, delay: float, scratch: Path) -> tuple[int, str]:
    """Run the CLI with ``scratch`` as its temporary folder and send ``sig`` after ``delay`` seconds."""
    scratch.mkdir()
    env = os.environ | {"TMPDIR": str(scratch)}
    p = subprocess.Popen([*CLI, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(delay)
    p.send_signal(sig)
    _, err = p.communicate(timeout=300)
    return p.returncode, err


@pytest.mark.parametrize("delay", [0.2, 3.0, 6.0])
def test_ctrl_c_at_any_time_exits_130_and_leaves_nothing(data, tmp_path, delay):
    out = tmp_path / "rec"
    argv = ["reconstruct", str(data / "scene"), "--method", "tsdf", "--planes", "32", "-o", str(out), "--quiet"]
    scratch = tmp_path.with_name(tmp_path.name + "-tmp")
    rc, err = _signal_at(argv, signal.SIGINT, delay, scratch)
    left_over = list(scratch.iterdir())  # temporary folders (the depth maps') go with the command
    if rc == 0:  # finished before the signal: complete output
        assert (out / "report.html").is_file()
        assert left_over == [], err
        return
    assert rc == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "interrupted" in err
    assert left_over == [], err
    left = list(tmp_path.iterdir())
    if left == [out]:  # the signal came after the one rename that publishes the folder: complete
        assert (out / "report.html").is_file() and (out / "mesh.ply").is_file() and (out / "run.json").is_file()
    else:
        assert left == []


def test_after_sigkill_the_same_command_succeeds_without_overwrite(data, tmp_path):
    out = tmp_path / "rec"
    argv = ["reconstruct", str(data / "scene"), "--method", "tsdf", "--planes", "32", "-o", str(out), "--quiet"]
    # killed as soon as the staging folder appears, so the kill lands mid-write on fast and slow machines;
    # nothing runs at a SIGKILL, so the temporary folders it leaves go to a scratch folder of the test's
    scratch = tmp_path.with_name(tmp_path.name + "-tmp")
    scratch.mkdir()
    env = os.environ | {"TMPDIR": str(scratch)}
    p = subprocess.Popen([*CLI, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    while p.poll() is None and not list(tmp_path.glob(".rec.*.part")) and time.monotonic() < deadline:
        time.sleep(0.01)
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=300)
    if p.returncode == 0 or out.exists():
        # the rename that publishes the folder came first: then the folder must be complete
        assert (out / "mesh.ply").is_file() and (out / "run.json").is_file()
        pytest.skip("the run published its output before the kill: nothing half-written to check")
    assert p.returncode == -signal.SIGKILL
    assert not out.exists()  # no half-written output under the final name; stale .part names may remain
    r = subprocess.run([*CLI, *argv], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (out / "mesh.ply").is_file() and (out / "run.json").is_file()


def test_results_are_identical_at_one_and_two_threads(data, tmp_path):
    """Meshes, depth maps and disparities do not depend on the thread count (report.html and run.json
    differ: they hold timings and the thread count)."""
    runs = []
    for threads in ("1", "2"):
        out = tmp_path / threads
        tsdf = ["reconstruct", str(data / "scene"), "--method", "tsdf", "--planes", "16", "-o", str(out / "tsdf")]
        argvs = [*_commands(data, out).values(), tsdf]
        runs += [[*argv, "--threads", threads, "--quiet"] for argv in argvs]
    # one process runs every command (each sets its own thread count, as --threads does): twelve
    # interpreter starts would take longer than the commands
    code = "import json, sys; from mvrecon.cli import main; sys.exit(max(main(a) for a in json.loads(sys.argv[1])))"
    r = subprocess.run([sys.executable, "-c", code, json.dumps(runs)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    files = {
        threads: {
            p.relative_to(tmp_path / threads): p.read_bytes()
            for p in (tmp_path / threads).rglob("*")
            if p.is_file() and p.suffix in (".ply", ".glb", ".obj", ".pfm", ".npz")
        }
        for threads in ("1", "2")
    }
    assert len(files["1"]) >= 10 and files["1"].keys() == files["2"].keys()
    differ = [str(k) for k in files["1"] if files["1"][k] != files["2"][k]]
    assert not differ, f"outputs differ between 1 and 2 threads: {differ}"


def test_an_interrupt_swallowed_by_a_c_callback_still_exits_130(monkeypatch, capsys):
    """A Ctrl-C that lands inside a C callback (numba's object-cache hook) cannot propagate: Python
    reports it as unraisable and the compilation then fails on its half-built library. The command
    still ends as an interrupted one: status 130, one line, no traceback."""
    import types

    import mvrecon.cli as cli
    import mvrecon.cli.datasets as datasets

    def swallowed(args):
        exc = KeyboardInterrupt()
        sys.unraisablehook(
            types.SimpleNamespace(
                exc_type=KeyboardInterrupt,
                exc_value=exc,
                exc_traceback=None,
                err_msg="Exception ignored on calling ctypes callback function",
                object=None,
            )
        )
        raise RuntimeError("no compiled object yet for <Library '_census_pad'>")

    monkeypatch.setattr(datasets, "cmd_info", swallowed)
    rc = cli.main(["info", "whatever"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 130 and len(err) == 1 and "interrupted" in err[0], err
    # without an interrupt the same failure is not dressed up as one
    monkeypatch.setattr(datasets, "cmd_info", lambda args: (_ for _ in ()).throw(RuntimeError("a bug")))
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["info", "whatever"])


def test_main_in_process_restores_the_callers_sigint_handler(tmp_path, capsys):
    import mvrecon.cli as cli

    def mine(signum, frame):
        raise KeyboardInterrupt

    original = signal.signal(signal.SIGINT, mine)
    try:
        assert cli.main(["info", str(tmp_path / "missing")]) == 2  # bad input
        assert signal.getsignal(signal.SIGINT) is mine
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        assert cli.main(["info", str(tmp_path / "missing")]) == 2
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, original)
    capsys.readouterr()


def test_importing_the_cli_leaves_ctrl_c_as_it_was():
    code = (
        "import signal\n"
        "def mine(signum, frame): raise KeyboardInterrupt\n"
        "signal.signal(signal.SIGINT, mine)\n"
        "import mvrecon.cli\n"
        "assert signal.getsignal(signal.SIGINT) is mine, signal.getsignal(signal.SIGINT)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_a_second_ctrl_c_lets_the_first_ones_clean_up_finish(monkeypatch, capsys):
    import mvrecon.cli as cli
    import mvrecon.cli.datasets as datasets

    done = []

    def command(args):
        try:
            signal.raise_signal(signal.SIGINT)  # the first Ctrl-C: the command unwinds
        finally:
            signal.raise_signal(signal.SIGINT)  # a second one, during the clean-up
            done.append(True)

    monkeypatch.setattr(datasets, "cmd_info", command)
    rc = cli.main(["info", "whatever"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 130 and done == [True] and len(err) == 1 and "interrupted" in err[0], err
