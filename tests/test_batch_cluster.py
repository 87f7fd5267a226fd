"""perturbed-brdf batch on a real cluster: a ``dask scheduler`` and two ``dask worker`` processes
started on their own and reached over TCP on 127.0.0.1, as a studio runs them.

Outputs are checked against the serial commands (bytes for maps, node trees and packed maps for
conversions); a worker killed under its task, SIGTERM to the batch, and the scheduler stopped
mid-batch against the files they leave and the next run. Process handling is
version-independent: the newest Blender only.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from conftest import NEWEST, ROOT, call_in_blender, run_bpy
from test_batch import GLTF, _alive, _cli, _height, _hidden, _recorded, _wait_for

pytestmark = pytest.mark.skipif(not NEWEST, reason="a cluster's processes, version-independent: the newest Blender only")


class Cluster:
    """A scheduler and its workers, each its own process group; ``address`` is tcp://127.0.0.1:PORT."""

    def __init__(self, folder: Path, workers: int = 2):
        folder.mkdir(parents=True, exist_ok=True)
        info = folder / "scheduler.json"
        self.log = open(folder / "cluster.log", "a")
        self.scheduler = self._start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                     "--scheduler-file", info)
        self.address = _wait_for(lambda: _address(info), 60)
        # --death-timeout: a worker whose scheduler is gone closes, and its task's Blender with it
        self.workers = [self._start("worker", self.address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                    "--host", "127.0.0.1", "--death-timeout", "5") for _ in range(workers)]
        _wait_for(lambda: len(self.worker_processes()) == workers, 60)
        from distributed import Client
        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(workers, timeout=60)

    def _start(self, *args) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "dask", *map(str, args)], cwd=ROOT, stdin=subprocess.DEVNULL,
                                stdout=self.log, stderr=self.log, start_new_session=True)

    def worker_processes(self) -> list[psutil.Process]:
        """The worker processes the nannies spawned (a task runs in one; a convert's Blender is its child)."""
        out = []
        for w in self.workers:
            with contextlib.suppress(psutil.Error):
                out += [c for c in psutil.Process(w.pid).children() if "spawn_main" in " ".join(c.cmdline())]  # not
                # multiprocessing's resource tracker, another child
        return out

    def processes(self) -> list[psutil.Process]:
        out = []
        for p in (self.scheduler, *self.workers):
            with contextlib.suppress(psutil.Error):
                q = psutil.Process(p.pid)
                out += [q, *q.children(recursive=True)]
        return out

    def close(self) -> None:
        procs = self.processes()
        for p in (self.scheduler, *self.workers):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
        for p in (self.scheduler, *self.workers):
            p.wait(timeout=30)
        _wait_for(lambda: not [q for q in procs if _alive(q)], 30)
        self.log.close()


def _address(info: Path) -> str | None:
    try:
        return json.loads(info.read_text())["address"]
    except (OSError, ValueError, KeyError):
        return None


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path / "cluster")
    try:
        yield c
    finally:
        c.close()


def _start_batch(*args, env=None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "perturbed_brdf.cli", "batch", *map(str, args), "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env=env)


def _task_blenders(cluster: Cluster) -> list[psutil.Process]:
    out = []
    for w in cluster.worker_processes():
        with contextlib.suppress(psutil.Error):
            out += [c for c in w.children(recursive=True) if "perturbed_brdf.cli" in " ".join(c.cmdline())]
    return out


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """Five scene files: the example scene (examples/scene_file.py) as .blend, and copies of the
    glTF test models (a conversion takes seconds: enough to act while one runs)."""
    d = tmp_path_factory.mktemp("cluster_scenes")
    glb = tmp_path_factory.mktemp("cluster_glb") / "scene.glb"  # not one of the five
    run_bpy("from inside_blender import scene_file_cases",
            f"scene_file_cases.build({str(d / 'scene.blend')!r}, {str(glb)!r})", "runtime.leave_after_gltf_export()")
    for i in range(4):
        g = GLTF / ("NormalTangentTest.glb", "NormalTangentMirrorTest.glb")[i % 2]
        shutil.copy(g, d / f"{g.stem}_{i}.glb")
    return sorted(d.iterdir())


def test_bake_and_convert_over_tcp_equal_the_serial_commands(tmp_path, cluster, scenes):
    maps, out, serial = tmp_path / "maps", tmp_path / "out", tmp_path / "serial"
    maps.mkdir(), serial.mkdir()
    for i in range(6):
        _height(maps / f"h{i}.png", i)
    p = _cli("batch", "bake", maps, "--out", out, "--scheduler", cluster.address, "--quiet", "--job-args", "--strength 8")
    assert p.returncode == 0 and "2 worker(s) of the cluster at tcp://127.0.0.1:" in p.stderr, p.stderr
    for i in range(6):
        assert _cli("bake", maps / f"h{i}.png", "-o", serial / f"h{i}.exr", "--strength", "8").returncode == 0
        assert (out / f"h{i}_offset.exr").read_bytes() == (serial / f"h{i}.exr").read_bytes()
    conv = tmp_path / "conv"
    inputs = [scenes[-1], scenes[0]]  # the .blend and a glTF model
    p = _cli("batch", "convert", *inputs, "--out", conv, "--scheduler", cluster.address, "--quiet")
    assert p.returncode == 0, p.stderr
    for f in inputs:
        one = serial / f.stem / f"{f.stem}.blend"  # a folder each: their maps beside them
        one.parent.mkdir()
        assert _cli("convert", f, "-o", one).returncode == 0
        a = call_in_blender("batch_cases.contents", str(conv / f"{f.stem}.blend"))
        assert a == call_in_blender("batch_cases.contents", str(one)) and a["materials"]
    assert _hidden(out) == [] and _hidden(conv) == []


def test_a_worker_killed_under_its_task_reruns_it_on_the_other(tmp_path, cluster, scenes):
    out = tmp_path / "out"
    p = _start_batch("convert", *scenes[:3], "--out", out, "--scheduler", cluster.address)
    blender = _wait_for(lambda: (b := _task_blenders(cluster)) and b[0])
    cmd = blender.cmdline()
    which = Path(cmd[cmd.index("convert") + 1])
    time.sleep(0.5)  # under way (a conversion takes seconds), not done
    assert str(which) not in _recorded(out)
    blender.parent().kill()  # the worker process; its nanny starts another
    _wait_for(lambda: not _alive(blender), 2.0)  # its Blender died with it
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    rec = _recorded(out)
    assert sorted(rec) == sorted(map(str, scenes[:3])) and all(e["result"]["ok"] for e in rec.values())
    assert _hidden(out) == []
    serial = tmp_path / "serial.blend"
    assert _cli("convert", which, "-o", serial).returncode == 0
    assert call_in_blender("batch_cases.contents", str(out / f"{which.stem}.blend")) == \
        call_in_blender("batch_cases.contents", str(serial))


#: Runs the CLI with its SIGTERM handler never installed: the power check of the SIGTERM test.
_NO_SIGTERM = ("import signal, sys\n"
               "real = signal.signal\n"
               "signal.signal = lambda s, h: None if s == signal.SIGTERM else real(s, h)\n"
               "from perturbed_brdf.cli import main\n"
               "sys.exit(main())\n")


@pytest.mark.parametrize("handled", [True, False], ids=["sigterm", "power-check-unhandled"])
def test_sigterm_mid_batch_stops_the_clusters_tasks_and_the_next_run_resumes(tmp_path, cluster, scenes, handled):
    out = tmp_path / "out"
    args = ["convert", *scenes, "--out", out, "--scheduler", cluster.address, "--quiet"]
    if handled:
        p = _start_batch(*args[:-1])
    else:
        p = subprocess.Popen([sys.executable, "-c", _NO_SIGTERM, "batch", *map(str, args)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    _wait_for(lambda: _recorded(out))  # one done
    _wait_for(lambda: len(_task_blenders(cluster)) == 2)  # two more under way, on both workers
    time.sleep(0.3)
    running = _task_blenders(cluster)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    if not handled:  # Python's default: killed where it stood
        assert p.returncode == -signal.SIGTERM and (out / ".batch.lock").exists()
        return
    assert p.returncode == 143, err
    assert "run the same command again to resume" in err and "Traceback" not in err, err
    assert not [b for b in running if _alive(b)]  # the tasks' Blenders were stopped, not left writing
    assert _hidden(out) == []
    done = _recorded(out)
    assert 1 <= len(done) < len(scenes)
    for f in out.glob("*.blend"):  # whatever is there is whole: it opens
        assert call_in_blender("batch_cases.contents", str(f))["materials"]
    p = _cli("batch", *args)
    assert p.returncode == 0 and f"{len(done)} done and unchanged, {len(scenes) - len(done)} to do" in p.stderr, p.stderr


def test_a_scheduler_stopped_mid_batch_is_one_line_and_the_next_run_resumes(tmp_path, cluster, scenes):
    out = tmp_path / "out"
    p = _start_batch("convert", *scenes, "--out", out, "--scheduler", cluster.address)
    _wait_for(lambda: _recorded(out))  # one done
    cluster.scheduler.kill()
    _, err = p.communicate(timeout=180)
    assert p.returncode == 1, err
    lines = [ln for ln in err.splitlines() if "lost the scheduler" in ln]
    assert len(lines) == 1 and cluster.address in lines[0] and "Traceback" not in err, err
    done = _recorded(out)
    assert 1 <= len(done) < len(scenes) and all(e["result"]["ok"] for e in done.values())
    assert not (out / ".batch.lock").exists()
    cluster.close()
    again = Cluster(tmp_path / "again")
    try:
        p = _cli("batch", "convert", *scenes, "--out", out, "--scheduler", again.address, "--quiet")
        assert p.returncode == 0 and f"{len(done)} done and unchanged" in p.stderr, p.stderr
    finally:
        again.close()
    assert _hidden(out) == []
