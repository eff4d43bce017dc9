"""Dask stages: per-view depth tasks, per-chunk fusion, a worker killed mid-run, reconstruct on a cluster.

One LocalCluster of two single-threaded worker processes serves the module (starting one costs a few
seconds); results are compared with the in-process code on the same inputs.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
from test_chunked_tsdf import assert_same_mesh

from mvrecon import distributed as D
from mvrecon.fusion.depth_fusion import FuseOptions, fuse_depths
from mvrecon.mvs import SweepOptions, compute_depths, read_depths, write_depths
from mvrecon.scenes import build_scene

OPTS = SweepOptions(planes=16, neighbors=2)


@pytest.fixture(scope="module")
def client():
    with D.connect("local:2") as c:
        yield c


@pytest.fixture(scope="module")
def ring():
    ds, _ = build_scene("sphere", {"rig.views": 8, "rig.second_ring_views": 0, "rig.width": 96, "rig.height": 72})
    return ds, compute_depths(ds, options=OPTS, progress=False)


def test_workers_are_single_threaded_with_one_numba_thread(client):
    def probe():
        import numba

        return numba.config.NUMBA_NUM_THREADS, os.environ.get("NUMBA_NUM_THREADS")

    got = client.run(probe)
    assert len(got) == 2 and all(v == (1, "1") for v in got.values()), got
    assert sorted(D.check_workers(client).values()) == [1, 1]


def test_sweep_tasks_equal_in_process_and_log_workers(client, ring, tmp_path):
    ds, ref = ring
    log = D.new_log(client, "local:2")
    res = D.sweep_depths(ds, client, OPTS, tmp_path / "d", progress=False, log=log)
    assert res.neighbors == ref.neighbors
    assert all(np.array_equal(a, b) for a, b in zip(ref.depths, res.depths, strict=True))
    assert all(np.array_equal(a, b) for a, b in zip(ref.confs, res.confs, strict=True))
    rec = log.record()
    assert sum(rec["tasks_per_worker"].values()) == len(ds) and set(rec["tasks_per_worker"]) <= set(rec["workers"])
    assert not list((tmp_path / "d").glob(".*part*"))  # atomic writes leave no temporary file


def test_distributed_fusion_equals_single_volume(client, ring, tmp_path):
    ds, ref = ring
    folder = write_depths(ds, ref, tmp_path / "dep")
    o = FuseOptions(voxel_size=0.015)
    single, _ = fuse_depths(ds, ref, o, progress=False)
    merged, info = D.fuse(ds, read_depths(ds, folder), o, client, chunk_blocks=3, progress=False)
    assert info["chunks"] >= 8
    assert_same_mesh(single, merged)


@pytest.mark.parametrize("fine", [0, 1])
def test_patchmatch_tasks_equal_patchmatch_all(client, tmp_path, fine):
    """Bit for bit, also with the full-resolution wave (half-resolution working scale, ``fine_iterations``)."""
    from mvrecon.mvs.patchmatch import PatchMatchOptions, patchmatch_all

    ds, _ = build_scene("sphere", {"rig.views": 6, "rig.second_ring_views": 0, "rig.width": 64, "rig.height": 48})
    scale = 0.5 if fine else 1.0
    o = PatchMatchOptions(scale=scale, iterations=2, geom_iterations=1, hull_range=False, fine_iterations=fine)
    ref = patchmatch_all(ds, o, progress=False)
    log = D.new_log(client, "local:2")
    got = D.patchmatch_depths(ds, client, o, tmp_path / "pm", work=tmp_path / "work", progress=False, log=log)
    assert got.neighbors == ref.neighbors and got.cost_history == ref.cost_history
    for i in range(len(ds)):
        assert np.array_equal(ref.depths[i], got.depths[i]) and np.array_equal(ref.confs[i], got.confs[i])
        assert np.array_equal(ref.normals[i], got.normals[i])
    assert (ref.depths[0] > 0).mean() > 0.2
    # the tasks write the normals into the depth folder beside the depths; the planes between waves are gone
    names = sorted(p.name for p in (tmp_path / "pm").glob("*.normal.pfm"))
    assert names == sorted(f"{v.stem}.normal.pfm" for v in ds.views)
    assert not list((tmp_path / "work").rglob("*.npz")) and not list((tmp_path / "work").rglob("*.npy"))
    assert sum(log.record()["tasks"]["PatchMatch"].values()) == len(ds)
    assert sum(log.record()["tasks"].get("full resolution", {}).values()) == (len(ds) if fine else 0)
    back = read_depths(ds, write_depths(ds, got, tmp_path / "folder"))
    assert all(np.array_equal(a, b) for a, b in zip(ref.normals, back.normals, strict=True))


def _kill_one_worker_when(client, ready):
    """In a thread: wait until ``ready()``, then SIGKILL one worker process (its nanny starts a new one).

    Returns the list the kill's time is appended to, and the thread.
    """
    pids = list(client.run(os.getpid).values())
    killed: list[float] = []

    def go():
        deadline = time.monotonic() + 60
        while not ready() and time.monotonic() < deadline:
            time.sleep(0.02)
        os.kill(pids[0], signal.SIGKILL)
        killed.append(time.monotonic())

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return killed, t


def test_worker_killed_mid_depth_stage_still_completes_with_the_same_mesh(client, tmp_path):
    ds, _ = build_scene("sphere", {"rig.views": 16, "rig.second_ring_views": 0, "rig.width": 96, "rig.height": 72})
    o = SweepOptions(planes=48, neighbors=2)
    ref = compute_depths(ds, options=o, progress=False)
    out = tmp_path / "d"
    killed, t = _kill_one_worker_when(client, lambda: len(list(out.glob("*.conf.pfm"))) >= 2)
    log = D.new_log(client)
    res = D.sweep_depths(ds, client, o, out, progress=False, log=log)
    done = time.monotonic()
    t.join(5)
    assert killed and killed[0] < done, "the worker was not killed during the depth stage"
    assert len(list(out.glob("*.conf.pfm"))) == len(ds) and not list(out.glob(".*part*"))
    assert all(np.array_equal(a, b) for a, b in zip(ref.depths, res.depths, strict=True))
    client.wait_for_workers(2, timeout=60)  # the nanny's new worker
    fo = FuseOptions(voxel_size=0.02)
    assert_same_mesh(fuse_depths(ds, ref, fo, progress=False)[0], D.fuse(ds, res, fo, client, progress=False)[0])


@pytest.mark.parametrize(
    "text,message",
    [("local:two", "whole number"), ("tcp://127.0.0.1:70000", "port must be 1-65535"), ("udp://h:1", "expected")],
)
def test_scheduler_strings_refused_in_one_line(text, message):
    from mvrecon.errors import InputError

    with pytest.raises(InputError, match=message) as e:
        D.parse_scheduler(text)
    assert "\n" not in str(e.value)
    assert str(D.parse_scheduler(" local:3 ")) == "local:3" and D.parse_scheduler("tcp://[::1]:8786").kind == "tcp"


def test_unreachable_scheduler_is_one_line_error():
    from mvrecon.errors import InputError

    with pytest.raises(InputError, match=r"cannot connect .*dask scheduler"), D.connect("tcp://127.0.0.1:9", timeout=1):
        pass


@pytest.mark.slow  # starts its own cluster in a subprocess: 20-25 s on 2 busy cores
def test_reconstruct_cli_on_local_cluster_equals_in_process(tmp_path):
    """``reconstruct --scheduler local:2`` (its own cluster) writes the in-process mesh and records the tasks."""
    import json
    import subprocess
    import sys

    import trimesh
    from conftest import TINY_CLI, render_scene

    import mvrecon as mv
    from mvrecon.methods import DepthFusionOptions
    from mvrecon.pipeline import reconstruct

    scene = render_scene(tmp_path / "scene", TINY_CLI, name="sphere")
    opts = DepthFusionOptions(sweep=SweepOptions(planes=16), fuse=FuseOptions(voxel_size=0.02))
    reconstruct(mv.load(scene), tmp_path / "here", method="tsdf", options=opts, progress=False)
    argv = [sys.executable, "-m", "mvrecon.cli", "reconstruct", str(scene), "-o", str(tmp_path / "dask")]
    argv += ["--method", "tsdf", "--planes", "16", "--voxel-size", "0.02", "--scheduler", "local:2", "--quiet"]
    r = subprocess.run(argv, capture_output=True, text=True, env={**os.environ, "NUMBA_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr
    here, there = (trimesh.load(tmp_path / d / "mesh.ply", process=False) for d in ("here", "dask"))
    assert len(here.faces) > 3000
    assert_same_mesh(here, there)
    rec = json.loads((tmp_path / "dask" / "run.json").read_text())["distributed"]
    assert rec["scheduler"] == "local:2" and len(rec["workers"]) == 2
    assert sum(rec["tasks"]["plane sweep"].values()) == 12 and sum(rec["tasks"]["filter"].values()) == 12
    assert json.loads((tmp_path / "here" / "run.json").read_text())["distributed"]["scheduler"] is None


def test_patchmatch_method_with_client_equals_in_process(client):
    from mvrecon.fusion.consistent import ConsistentFuseOptions
    from mvrecon.methods import PatchMatchFusionOptions, run
    from mvrecon.mvs.patchmatch import PatchMatchOptions

    ds, _ = build_scene("sphere", {"rig.views": 6, "rig.second_ring_views": 0, "rig.width": 64, "rig.height": 48})
    pm = PatchMatchOptions(scale=1.0, iterations=2, geom_iterations=1, hull_range=False)
    o = PatchMatchFusionOptions(patchmatch=pm, fuse=ConsistentFuseOptions(voxel_size=0.03))
    here = run("patchmatch", ds, o, progress=False, evaluate=False)
    there = run("patchmatch", ds, o, progress=False, evaluate=False, client=client)
    assert np.array_equal(here.mesh.faces, there.mesh.faces) and np.array_equal(here.mesh.vertices, there.mesh.vertices)
    assert sum(there.distributed["tasks"]["geometric pass"].values()) == len(ds)
    carve = run("silhouette", ds, progress=False, evaluate=False, client=client)
    assert carve.distributed["scheduler"] is None  # carving runs in one process, and says so


@pytest.mark.slow  # starts a `dask scheduler` and two `dask worker` processes: about 30 s on 2 busy cores
def test_reconstruct_against_external_dask_scheduler_equals_in_process(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    import trimesh
    from conftest import TINY_CLI, render_scene

    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    sched_file = tmp_path / "scheduler.json"
    procs = [
        subprocess.Popen([bin_dir / "dask", "scheduler", "--no-dashboard", "--port", "0", "--scheduler-file",
                          str(sched_file)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(
                subprocess.Popen([bin_dir / "dask", "worker", address, "--nthreads", "1", "--no-dashboard"], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            )  # fmt: skip
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)  # both in before the run, so both get tasks
        scene = render_scene(tmp_path / "scene", TINY_CLI, name="sphere")
        common = ["--method", "tsdf", "--planes", "16", "--voxel-size", "0.02", "--quiet"]
        for name, extra in (("here", []), ("there", ["--scheduler", address])):
            argv = [sys.executable, "-m", "mvrecon.cli", "reconstruct", str(scene), "-o", str(tmp_path / name)]
            r = subprocess.run([*argv, *common, *extra], capture_output=True, text=True, env=env)
            assert r.returncode == 0, r.stderr
        here, there = (trimesh.load(tmp_path / d / "mesh.ply", process=False) for d in ("here", "there"))
        assert_same_mesh(here, there)
        rec = json.loads((tmp_path / "there" / "run.json").read_text())["distributed"]
        assert rec["scheduler"] == address and len(rec["workers"]) == 2
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(30)
