"""perturbed-brdf batch: a library on a Dask LocalCluster of two workers.

The batch's answers are checked against the serial commands run here (byte-identical maps, the
same converted node trees and packed maps, the same per-material rows); its failures, a worker
killed under a task and Ctrl-C against the files they leave. The planning and the report's
arithmetic are tested without a process (the newest Blender only: they never touch bpy).
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from conftest import NEWEST, ROOT, call_in_blender, run_bpy
from perturbed_brdf.core import imageio
from perturbed_brdf.jobs import batch, batch_keys, batch_plan, batch_record, batch_run, batch_tasks
from perturbed_brdf.jobs.refusal import Refused
from perturbed_brdf.reports import batch_report
from perturbed_brdf.reports.compare_report import md_html

GLTF = ROOT / "tests" / "data" / "gltf"
COMPARE_ARGS = "--quick --no-timing --resolution 48x36 --methods exact --sines exact"  # 5 rows, not 10


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def _batch(*args, timeout=600):
    return _cli("batch", *args, "--quiet", timeout=timeout)


def _height(path: Path, seed: int, size: int = 64) -> Path:
    h = np.random.default_rng(seed).random((size, size, 1)).astype(np.float32)
    imageio.write_image(path, h, "png16")
    return path


def _hidden(folder: Path) -> list[str]:
    """What an interrupted writer of ours would leave: hidden files and folders (the lock apart)."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob(".*"))  # .batch.lock too: gone when it ends


def _rows(out: Path) -> dict:
    return {r["name"]: r for r in json.loads((out / "report.json").read_text())["rows"]}


# ------------------------------------------------------------------ planning (no process)

def test_inputs_come_from_files_folders_globs_and_manifests_once_each(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    a, b = _height(maps / "a.png", 1, 8), _height(maps / "b.png", 2, 8)
    (maps / ".a.png.tmp.png").write_bytes(b"a temporary")  # hidden: never an input
    (maps / "notes.md").write_text("not an image")
    (tmp_path / "list.txt").write_text("# the library\nmaps/b.png\n\nmaps/a.png\n")
    (tmp_path / "list.json").write_text(json.dumps(["maps/a.png", "maps/missing.png"]))
    (tmp_path / "alias.png").symlink_to(a)  # another name for a.png: still once
    (tmp_path / "linked").symlink_to(maps)
    got = batch_plan.collect("bake", [str(maps), str(tmp_path / "*" / "b.png"), str(tmp_path / "list.txt"),
                                      str(tmp_path / "list.json"), str(tmp_path / "alias.png"),
                                      str(tmp_path / "linked" / "b.png")])
    assert got == [a, b, maps / "missing.png"]  # in order, once each; a manifest's missing file is its task's failure
    with pytest.raises(batch_plan.PlanError, match="missing.png: not found"):  # a missing path on the command line
        batch_plan.collect("bake", [str(maps), str(tmp_path / "missing.png")])
    assert batch_plan.collect("convert", [str(GLTF)]) == sorted(GLTF.glob("*.glb"))
    for bad, why in (([str(tmp_path / "nothing*.png")], "matches no bake inputs"), ([str(GLTF)], "holds no bake inputs")):
        with pytest.raises(batch_plan.PlanError, match=why):
            batch_plan.collect("bake", bad)
    (tmp_path / "empty.txt").write_text("# nothing\n")
    with pytest.raises(batch_plan.PlanError, match="lists no inputs"):
        batch_plan.collect("bake", [str(tmp_path / "empty.txt")])
    (tmp_path / "bad.json").write_text('{"a": 1}')
    with pytest.raises(batch_plan.PlanError, match="a list of paths"):
        batch_plan.collect("bake", [str(tmp_path / "bad.json")])


def test_outputs_are_named_by_stem_and_a_batch_writing_one_twice_or_over_an_input_is_refused(tmp_path):
    t = batch_plan.tasks("convert", [tmp_path / "x" / "a.glb"], tmp_path / "out")
    assert (t[0].out, t[0].extra) == (tmp_path / "out" / "a.blend", tmp_path / "out" / "a_maps")
    assert batch_plan.tasks("bake", [tmp_path / "h.png"], tmp_path, "png16")[0].out == tmp_path / "h_offset.png"
    assert batch_plan.tasks("compare", [tmp_path / "s.blend"], tmp_path / "o")[0].out == tmp_path / "o" / "s"
    with pytest.raises(batch_plan.PlanError, match="would both write"):
        batch_plan.tasks("convert", [tmp_path / "x" / "a.glb", tmp_path / "y" / "a.blend"], tmp_path / "out")
    with pytest.raises(batch_plan.PlanError, match="would replace the input"):
        batch_plan.tasks("convert", [tmp_path / "a.glb", tmp_path / "a.blend"], tmp_path)
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "h.png").write_bytes(b"")
    (tmp_path / "h_offset.exr").symlink_to(tmp_path / "maps" / "h.png")  # an output that is an input by another name
    with pytest.raises(batch_plan.PlanError, match="would replace the input"):
        batch_plan.tasks("bake", [tmp_path / "maps" / "h.png"], tmp_path)


def test_the_key_follows_the_inputs_bytes_a_gltfs_own_files_and_the_settings(tmp_path):
    (tmp_path / "m.bin").write_bytes(b"\0" * 16)
    gltf = tmp_path / "m.gltf"
    gltf.write_text(json.dumps({"buffers": [{"uri": "m.bin"}, {"uri": "data:application/octet-stream;base64,AA=="}],
                                "images": [{"uri": "gone.png"}]}))
    files = batch_keys.dependencies(gltf)
    assert files == [gltf, tmp_path / "m.bin", tmp_path / "gone.png"]  # the input first; data: URIs are inside it
    k = batch_keys.content_key(files, "s")
    assert k == batch_keys.content_key(files, "s") and k != batch_keys.content_key(files, "t")
    (tmp_path / "m.bin").write_bytes(b"\1" * 16)  # the model's buffer changed, not the .gltf
    assert batch_keys.content_key(files, "s") != k
    k = batch_keys.content_key(files, "s")
    (tmp_path / "gone.png").write_bytes(b"now here")  # a missing file that appears changes it too
    assert batch_keys.content_key(files, "s") != k
    assert batch_keys.content_key([tmp_path / "gone.glb"], "s") is None
    s1 = batch_keys.settings_key("bake", ["--strength", "8"], {"numpy": "1"})
    assert s1 != batch_keys.settings_key("bake", ["--strength", "9"], {"numpy": "1"})
    assert s1 != batch_keys.settings_key("bake", ["--strength", "8"], {"numpy": "2"})


def test_a_file_is_unchanged_while_its_size_and_time_are(tmp_path):
    a, gone = tmp_path / "a.png", tmp_path / "gone.png"
    a.write_bytes(b"1234")
    st = batch_keys.stat([a, gone])
    assert st[1] == [str(gone), None, None] and batch_keys.unchanged(json.loads(json.dumps(st)))  # as the record keeps it
    os.utime(a, ns=(st[0][2], st[0][2] + 1))
    assert not batch_keys.unchanged(st)
    st = batch_keys.stat([a, gone])
    gone.write_bytes(b"")
    assert not batch_keys.unchanged(st)


def _entry(path: Path, ok=True, key="k1", settings="s1") -> dict:
    return {"key": key, "settings": settings, "files": batch_keys.stat([path]), "result": {"ok": ok}}


def test_the_record_skips_only_an_unchanged_success_whose_output_is_there(tmp_path):
    src = tmp_path / "a.png"
    src.write_bytes(b"map")
    t = batch_plan.Task("bake", src, tmp_path / "a_offset.exr")
    st = batch_record.State(tmp_path)
    st.record(t, _entry(src))
    assert not st.skip(t, "s1")  # no output
    t.out.write_bytes(b"x")
    again = batch_record.State(tmp_path)  # read back from the journal, no batch.json yet
    assert not (tmp_path / "batch.json").exists()
    assert again.skip(t, "s1") and not again.skip(t, "s2") and again.prior(t, "s1") == "k1" and again.prior(t, "s2") is None
    os.utime(src, ns=(1, 1))  # touched: the client cannot tell, the worker compares the key it reads
    assert not again.skip(t, "s1") and again.prior(t, "s1") == "k1"
    again.record(t, {**_entry(src), "result": {"ok": True, "detail": {"psnr_db": float("inf")}}})  # identical images
    again.compact()
    assert batch_record.State(tmp_path).entry("bake", src)["result"]["detail"]["psnr_db"] == float("inf")
    again.record(t, _entry(src, ok=False))
    again.compact()
    assert not (tmp_path / batch_record.JOURNAL_NAME).exists()
    back = batch_record.State(tmp_path)
    assert not back.skip(t, "s1") and back.prior(t, "s1") is None
    assert back.entry("bake", src)["result"] == {"ok": False}


def test_a_journal_cut_short_by_a_kill_keeps_every_whole_line(tmp_path):
    tasks = [batch_plan.Task("bake", tmp_path / f"{n}.png", tmp_path / f"{n}_offset.exr") for n in "abc"]
    st = batch_record.State(tmp_path)
    for t in tasks:
        t.src.write_bytes(b"map")
        t.out.write_bytes(b"out")
        st.record(t, _entry(t.src))
    journal = tmp_path / batch_record.JOURNAL_NAME
    text = journal.read_text()
    journal.write_text(text[:-25])  # the last line half-written
    back = batch_record.State(tmp_path)
    assert [back.skip(t, "s1") for t in tasks] == [True, True, False]
    (tmp_path / "batch.json").write_text("{not json")
    with pytest.raises(batch_plan.PlanError, match="unreadable"):
        batch_record.State(tmp_path)
    (tmp_path / "batch.json").write_text(json.dumps({"format": 1, "kinds": {"bake": {str(tasks[0].src): {}}}}))
    old = batch_record.State(tmp_path)  # an earlier version's record: nothing of it can match
    assert "earlier version" in old.notice and old.entry("bake", tasks[0].src) == _entry(tasks[0].src)  # the journal's
    (tmp_path / "batch.json").write_text(json.dumps({"format": 99}))
    with pytest.raises(batch_plan.PlanError, match="another version"):
        batch_record.State(tmp_path)


def test_small_bakes_are_chunked_and_scene_files_are_not(tmp_path):
    tasks = [batch_plan.Task("bake", tmp_path / f"{i}.png", tmp_path / f"{i}_offset.exr") for i in range(1000)]
    got = batch_plan.chunks(tasks, 2, [1000] * 1000)
    assert [t for c in got for t in c] == tasks and max(map(len, got)) == batch_plan.CHUNK_TASKS
    assert len(batch_plan.chunks(tasks[:40], 2, [1000] * 40)) == 8  # 4 a worker: 5 maps each
    big = batch_plan.CHUNK_BYTES // 2 + 1
    assert [len(c) for c in batch_plan.chunks(tasks[:5], 1, [big, big, 1, big, 1])] == [1, 2, 2]
    scenes = [batch_plan.Task("convert", tmp_path / f"{i}.glb", tmp_path / f"{i}.blend") for i in range(3)]
    assert batch_plan.chunks(scenes, 1, [1, 1, 1]) == [[s] for s in scenes]


def test_leftovers_are_found_in_one_listing_and_nothing_else_goes(tmp_path):
    from perturbed_brdf.jobs import refusal
    assert refusal.PROBE_PREFIX == ".perturbed-brdf-probe-"  # the names below
    tasks = [batch_plan.Task("bake", tmp_path / "m" / f"h{i}.png", tmp_path / f"h{i}_offset.exr") for i in range(3)]
    tasks.append(batch_plan.Task("compare", tmp_path / "s.blend", tmp_path / "s"))
    keep = [tmp_path / n for n in ("h0_offset.exr", ".batch.lock", ".h9_offset.exr.x1.exr", ".h0_offset.exrX", "batch.json")]
    for p in keep:
        p.write_bytes(b"")
    gone = [tmp_path / ".h0_offset.exr.ab12.exr", tmp_path / ".h2_offset.exr.zz.exr"]
    for p in gone:
        p.write_bytes(b"")
    stage, old = tmp_path / ".s.partial-x1", tmp_path / ".s.old-q"
    (stage / "deep").mkdir(parents=True)
    (old / "s").mkdir(parents=True)
    # a probe folder a killed task left (refusal.writable_folder): empty, it goes; with anything
    # in it, it is no probe of ours and stays
    probe, full = tmp_path / ".perturbed-brdf-probe-k1", tmp_path / ".perturbed-brdf-probe-k2"
    probe.mkdir()
    (full / "x").mkdir(parents=True)
    keep.append(full)
    batch_tasks.clean_all(tasks)
    assert all(p.exists() for p in keep) and not any(p.exists() for p in gone + [stage, old, probe])


def test_a_cancelled_task_tells_its_job_to_end_and_kills_it_only_if_it_will_not(tmp_path, monkeypatch):
    """A batch cancelled under a task: its job gets SIGTERM first, so the job's own clean-up runs
    (a compare's temporary copy of the scene goes with it); one that ignores SIGTERM is killed
    after the grace. Stand-in jobs without bpy: one that writes a file on SIGTERM, one that
    ignores it. Power: killed at once, the first would write nothing."""
    ended, ready = tmp_path / "ended", tmp_path / "ready"
    polite = ("import signal, sys, time\n"
              f"signal.signal(signal.SIGTERM, lambda *a: (open({str(ended)!r}, 'w').write('clean'), sys.exit(143)))\n")
    stubborn = "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
    monkeypatch.setattr(batch_tasks, "END_GRACE_S", 1.0)
    for script in (polite, stubborn):
        ready.unlink(missing_ok=True)
        script += f"open({str(ready)!r}, 'w').close()\ntime.sleep(60)\n"  # cancelled once its handler is set
        t0 = time.perf_counter()
        with pytest.raises(batch_tasks._Stopped):
            batch_tasks._run_child([sys.executable, "-c", script], 300, stop=ready.exists)
        assert time.perf_counter() - t0 < 30
    assert ended.read_text() == "clean"


def test_job_args_are_the_jobs_own_and_never_the_batchs(tmp_path):
    words, ns = batch.job_args("bake", "--strength 8 --layout cos")
    assert words == ["--strength", "8", "--layout", "cos"] and ns.strength == 8.0
    assert batch.job_args("compare", "--quick --no-timing")[1].no_timing
    for kind, text, why in (("bake", "-o x.exr", "set by the batch"), ("convert", "--maps=m", "set by the batch"),
                            ("compare", "--scene-file a.blend", "set by the batch"),
                            ("bake", "--strenght 8", "unrecognized"), ("bake", "--strength", "expected one argument"),
                            ("bake", "extra.png", "unrecognized arguments: extra.png"), ("bake", "--layout 'cos", "quotation"),
                            ("convert", "--backend gpu", "invalid choice"), ("bake", "--str 8", "unrecognized")):
        with pytest.raises(batch_plan.PlanError, match=why):
            batch.job_args(kind, text)


def test_a_timed_compare_never_shares_a_machine(tmp_path):
    one = {"a": {"host": "m1", "nthreads": 1}, "b": {"host": "m2", "nthreads": 1}}
    batch_run.check_machines(one)
    with pytest.raises(batch_plan.PlanError, match="m1 runs 2 workers"):
        batch_run.check_machines({**one, "c": {"host": "m1", "nthreads": 1}})
    with pytest.raises(batch_plan.PlanError, match="single-threaded"):
        batch_run.check_machines({"a": {"host": "m1", "nthreads": 2}})
    import argparse
    p = argparse.ArgumentParser()
    batch.add_arguments(p)
    ns = p.parse_args(["compare", str(tmp_path / "s.blend"), "--out", str(tmp_path / "o"), "--workers", "2"])
    with pytest.raises(Refused, match="needs the machine to itself"):  # exit 2 (cli.main), before any work
        batch.run(ns)
    assert not (tmp_path / "o").exists()
    ns = p.parse_args(["compare", str(tmp_path / "s.blend"), "--out", str(tmp_path / "o"), "--workers", "2",
                       "--job-args=--no-timing"])
    assert batch.job_args("compare", ns.job_args)[1].no_timing


def test_the_library_report_names_every_input_and_what_became_of_it(tmp_path):
    tasks = [batch_plan.Task("convert", tmp_path / f"{n}.glb", tmp_path / f"{n}.blend") for n in "abc"]
    results = [{"input": "a", "output": "a.blend", "ok": True, "message": "", "seconds": 2.0,
                "detail": {"converted": {"M": "M (Perturbed BRDF)"}, "left": {"B": "its relief comes from a Bump node"}}},
               {"input": "b", "output": "b.blend", "ok": False, "message": "b.glb: the glTF importer could not read it"},
               None]
    r = batch_report.build("convert", results, tasks, ran=2, skipped=0, wall_s=3.0, workers="2", job_args=[])
    assert (r["ok"], r["failed"], r["pending"]) == (1, 1, 1)
    md = batch_report.to_markdown(r)
    assert "| a.glb | a.blend | M | B: its relief comes from a Bump node |" in md
    assert "## Failed\n\n- b.glb: the glTF importer could not read it" in md
    assert "## Not done" in md and "c.glb: not done" in md
    page = batch_report.to_html(r)  # its tables and lists written directly: what Python-Markdown makes of them
    assert re.sub(r"\s+", "", md_html(md)) in re.sub(r"\s+", "", page)
    r["rows"][0]["name"] = "a_*odd*_<name>.glb"  # a file name is text, not markup
    assert "<td>a_*odd*_&lt;name&gt;.glb</td>" in batch_report.to_html(r)
    r["rows"][0]["seconds"] = float("nan")
    batch_report.write(tmp_path, r)  # JSON has no NaN: null in the file
    assert json.loads((tmp_path / "report.json").read_text())["rows"][0]["seconds"] is None
    per = {"native": {"levels_p99": 0}, "exact/cubic": {"levels_p99": 18, "psnr_db": 40.0},
           "exact/exact": {"levels_p99": 1, "psnr_db": 70.0}, "exact/map": {"levels_p99": 1, "psnr_db": 71.0}}
    assert batch_report.closest(per)[0] == "exact/map"  # fewest levels, then the higher PSNR; never native


# ------------------------------------------------------------------ the batch, run

@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """The example scene file (examples/scene_file.py) as .blend and .glb."""
    d = tmp_path_factory.mktemp("batch_scenes")
    run_bpy("from inside_blender import scene_file_cases",
            f"scene_file_cases.build({str(d / 'scene.blend')!r}, {str(d / 'scene.glb')!r})",
            "runtime.leave_after_gltf_export()")  # Blender 4.2 would crash at exit after the export
    return d


@pytest.mark.skipif(not NEWEST, reason="bake runs no Blender: version-independent, the newest Blender only")
def test_batch_bake_equals_the_serial_command_and_a_second_run_redoes_only_what_changed(tmp_path):
    maps, out, serial = tmp_path / "maps", tmp_path / "out", tmp_path / "serial"
    maps.mkdir(), serial.mkdir()
    for i in range(3):
        _height(maps / f"h{i}.png", i)
    (maps / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n not an image")
    shutil.copy(ROOT / "tests" / "data" / "ntp" / "r_normal_map.png", maps / "nm.png")  # a normal map baked as heights
    p = _batch("bake", maps, "--out", out, "--workers", "2", "--job-args", "--strength 8 --layout cos")
    assert p.returncode == 1, p.stderr
    rows = _rows(out)
    assert [n for n, r in rows.items() if not r["ok"]] == ["broken.png"]
    # its warning reaches the console as the single bake's does
    s = _cli("bake", maps / "nm.png", "-o", serial / "nm.exr", "--strength", "8", "--layout", "cos")
    warned = [ln.split("warning: ", 1)[1] for ln in s.stderr.splitlines() if "warning:" in ln]
    assert warned and "looks like a tangent-space normal map" in warned[0], s.stderr
    assert [ln.split("warning: ", 1)[1] for ln in p.stderr.splitlines() if "batch: warning:" in ln] == warned
    assert "broken.png" in rows["broken.png"]["message"] and "\n" not in rows["broken.png"]["message"]
    for i in range(3):
        s = _cli("bake", maps / f"h{i}.png", "-o", serial / f"h{i}.exr", "--strength", "8", "--layout", "cos")
        assert s.returncode == 0, s.stderr
        assert (out / f"h{i}_offset.exr").read_bytes() == (serial / f"h{i}.exr").read_bytes()
    assert _hidden(out) == []
    before = {i: (out / f"h{i}_offset.exr").stat().st_mtime_ns for i in range(3)}
    (maps / "broken.png").unlink()
    p = _batch("bake", maps, "--out", out, "--job-args", "--strength 8 --layout cos")
    assert p.returncode == 0 and "4 done and unchanged, 0 to do" in p.stderr, p.stderr
    os.utime(maps / "h2.png")  # touched, not changed: the client sends it, the worker reads the same key
    p = _batch("bake", maps, "--out", out, "--job-args", "--strength 8 --layout cos")
    assert p.returncode == 0 and "3 done and unchanged, 1 to do" in p.stderr and "(0 run, 4 unchanged)" in p.stderr, p.stderr
    st = (maps / "h0.png").stat()
    _height(maps / "h0.png", 98)  # same size, new bytes, old time: the client reads no bytes, so it cannot tell
    os.utime(maps / "h0.png", ns=(st.st_atime_ns, st.st_mtime_ns))
    assert (maps / "h0.png").stat().st_size == st.st_size
    p = _batch("bake", maps, "--out", out, "--job-args", "--strength 8 --layout cos")
    assert p.returncode == 0 and "4 done and unchanged, 0 to do" in p.stderr, p.stderr
    _height(maps / "h0.png", 0)  # as it was
    _height(maps / "h1.png", 99)  # changed
    p = _batch("bake", maps, "--out", out, "--job-args", "--strength 8 --layout cos")
    assert p.returncode == 0 and "2 done and unchanged, 2 to do" in p.stderr and "(1 run, 3 unchanged)" in p.stderr, p.stderr
    after = {i: (out / f"h{i}_offset.exr").stat().st_mtime_ns for i in range(3)}
    assert after[0] == before[0] and after[2] == before[2] and after[1] != before[1]
    s = _cli("bake", maps / "h1.png", "-o", serial / "h1_new.exr", "--strength", "8", "--layout", "cos")
    assert (out / "h1_offset.exr").read_bytes() == (serial / "h1_new.exr").read_bytes()
    p = _batch("bake", maps, "--out", out, "--job-args", "--strength 9 --layout cos")  # other options: all redone
    assert "0 done and unchanged, 4 to do" in p.stderr, p.stderr


@pytest.mark.skipif(not NEWEST, reason="the batch's own code runs no Blender; the conversion it calls runs on every "
                                       "Blender in test_convert.py: the newest Blender only")
def test_batch_convert_equals_the_serial_command_and_a_bad_input_stops_nothing(tmp_path, scenes):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "corrupt.glb").write_bytes(b"glTF\x02\x00\x00\x00 truncated")
    blend = bad / "truncated.blend"
    whole = (scenes / "scene.blend").read_bytes()
    blend.write_bytes(whole[:len(whole) // 2])
    out, serial = tmp_path / "out", tmp_path / "serial"
    serial.mkdir()
    p = _batch("convert", GLTF, bad / "corrupt.glb", blend, "--out", out, "--workers", "2",
               "--job-args", "--backend nodes")
    assert p.returncode == 1, p.stderr
    rows = _rows(out)
    assert sorted(n for n, r in rows.items() if r["ok"]) == sorted(g.name for g in GLTF.glob("*.glb"))
    for name in ("corrupt.glb", "truncated.blend"):
        msg = rows[name]["message"]
        assert name in msg and "\n" not in msg and f"FAILED {msg}" in p.stderr
    for g in GLTF.glob("*.glb"):
        s = _cli("convert", g, "-o", serial / f"{g.stem}.blend", "--backend", "nodes", "--json", serial / f"{g.stem}.json")
        assert s.returncode == 0, s.stderr
        rec = json.loads((serial / f"{g.stem}.json").read_text())
        assert rows[g.name]["detail"]["converted"] == rec["converted"] and rows[g.name]["detail"]["left"] == rec["left"]
        a = call_in_blender("batch_cases.contents", str(out / f"{g.stem}.blend"))
        b = call_in_blender("batch_cases.contents", str(serial / f"{g.stem}.blend"))
        assert a == b and any(" (Perturbed BRDF)" in m for m in a["materials"]) and all(a["images"].values())
    assert _hidden(out) == []


@pytest.mark.skipif(not NEWEST, reason="the batch's key is version-independent (Blender Asset Tracer reads the file, "
                                       "not Blender): the newest Blender only")
def test_a_changed_texture_beside_a_blend_redoes_that_convert_and_nothing_else(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    call_in_blender("batch_cases.with_dependencies", str(lib), str(ROOT / "tests" / "data" / "ntp" / "r_normal_map.png"))
    assert set(batch_keys.dependencies(lib / "main.blend")) == {lib / n for n in ("main.blend", "nm.png", "lib.blend",
                                                                                   "lib_tex.png")}
    other = Path(shutil.copy(GLTF / "NormalTangentTest.glb", tmp_path / "other.glb"))
    out = tmp_path / "out"

    def again(todo: int, ran: int):
        before = {n: (out / f"{n}.blend").stat().st_mtime_ns for n in ("main", "other")}
        p = _batch("convert", lib / "main.blend", other, "--out", out, "--workers", "2")
        assert p.returncode == 0 and f"{2 - todo} done and unchanged, {todo} to do" in p.stderr \
            and f"({ran} run, {2 - ran} unchanged)" in p.stderr, p.stderr
        return {n for n in before if (out / f"{n}.blend").stat().st_mtime_ns != before[n]}

    p = _batch("convert", lib / "main.blend", other, "--out", out, "--workers", "2")
    assert p.returncode == 0, p.stderr
    assert again(0, 0) == set()
    os.utime(lib / "lib_tex.png")  # touched: read again on a worker, the same key
    assert again(1, 0) == set()
    shutil.copy(ROOT / "tests" / "data" / "ntp" / "r_normal_map_reversed_y.png", lib / "lib_tex.png")  # the linked library's
    assert again(1, 1) == {"main"}
    shutil.copy(ROOT / "tests" / "data" / "ntp" / "r_normal_map_reversed_y.png", lib / "nm.png")  # the file's own texture
    assert again(1, 1) == {"main"}
    assert _hidden(out) == []


def _descendant(pid: int, word: str):
    """A descendant of ``pid`` whose command line has ``word``, not a fork of ``pid`` itself: a
    process the batch forks (to exec a Dask worker or a tool) has the batch's own command line
    until its exec, and the batch's has the word too (killing it for a task once failed the test)."""
    try:
        own = psutil.Process(pid).cmdline()
        return next((c for c in psutil.Process(pid).children(recursive=True)
                     if word in " ".join(cmd := c.cmdline()) and cmd != own), None)
    except psutil.Error:
        return None


def _with_cmdline(proc):
    """(``proc``, its command line) while it runs, else None."""
    try:
        return (proc, proc.cmdline()) if proc is not None else None
    except psutil.Error:
        return None


def _alive(proc: psutil.Process) -> bool:
    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _wait_for(predicate, timeout: float = 120.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        got = predicate()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError("timed out waiting")


def _as_in_a_terminal() -> None:
    # a foreground command in a terminal has Ctrl-C's default; a suite started in the background
    # by a non-interactive shell (a CI runner) hands its children SIGINT ignored, as Unix does
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "perturbed_brdf.cli", "batch", *map(str, args), "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_as_in_a_terminal)


def _recorded(out: Path) -> dict:
    """The inputs recorded so far: batch.json's, and the journal's while the batch runs (one JSON
    line a result; a line being written is not yet one)."""
    got = {}
    with contextlib.suppress(OSError, ValueError, KeyError):
        got.update(json.loads((out / "batch.json").read_text())["kinds"]["convert"])
    with contextlib.suppress(OSError):
        for line in (out / "batch.journal.jsonl").read_text().splitlines():
            with contextlib.suppress(ValueError):
                rec = json.loads(line)
                got[rec["src"]] = rec["entry"]
    return got


@pytest.mark.skipif(not NEWEST, reason="process handling, version-independent: the newest Blender only")
def test_a_worker_killed_under_its_task_reruns_it_and_nothing_is_lost_or_written_twice(tmp_path, scenes):
    out = tmp_path / "out"
    inputs = [scenes / "scene.blend", GLTF / "NormalTangentTest.glb"]
    p = _start("convert", *inputs, "--out", out, "--workers", "1")
    # the command line read when the task's process is found (read later, a process that has
    # ended has none)
    child, cmd = _wait_for(lambda: _with_cmdline(_descendant(p.pid, "perturbed_brdf.cli")))
    time.sleep(0.5)  # the task is under way (a conversion takes seconds), not yet done
    which = Path(cmd[cmd.index("convert") + 1])
    target = out / f"{which.stem}.blend"
    assert not target.exists() and str(which) not in _recorded(out)
    worker = child.parent()
    worker.kill()
    # its Blender died with it (the conversion would take a second or more yet)
    _wait_for(lambda: not child.is_running() or child.status() == psutil.STATUS_ZOMBIE, 1.0)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    rec = _recorded(out)
    assert sorted(rec) == sorted(map(str, inputs)) and all(e["result"]["ok"] for e in rec.values())
    assert target.exists() and _hidden(out) == []
    serial = tmp_path / "serial.blend"
    assert _cli("convert", which, "-o", serial).returncode == 0
    assert call_in_blender("batch_cases.contents", str(target)) == call_in_blender("batch_cases.contents", str(serial))


@pytest.mark.skipif(not NEWEST, reason="signals and resuming, version-independent: the newest Blender only")
@pytest.mark.parametrize("how", ["ctrl-c", "sigterm", "sigterm-group"])
def test_ctrl_c_or_sigterm_leaves_no_half_written_output_and_the_next_run_resumes(tmp_path, scenes, how):
    out = tmp_path / "out"
    inputs = [scenes / "scene.blend"]
    for i in range(4):  # enough that, whatever the machine's load, tasks are still to come at Ctrl-C
        g = GLTF / ("NormalTangentTest.glb", "NormalTangentMirrorTest.glb")[i % 2]
        inputs.append(Path(shutil.copy(g, tmp_path / f"{g.stem}_{i}.glb")))
    p = _start("convert", *inputs, "--out", out, "--workers", "1")
    first = _wait_for(lambda: _descendant(p.pid, "perturbed_brdf.cli"))
    _wait_for(lambda: _recorded(out))  # one done
    second = _wait_for(lambda: (c := _descendant(p.pid, "perturbed_brdf.cli")) and c.pid != first.pid and c)
    time.sleep(0.3)
    assert p.poll() is None and second.is_running() and len(_recorded(out)) < len(inputs) - 1
    tree = psutil.Process(p.pid).children(recursive=True)  # the cluster's workers and the tasks' Blenders
    if how == "ctrl-c":
        os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends: the whole group
    elif how == "sigterm":
        p.send_signal(signal.SIGTERM)  # kill PID
    else:
        os.killpg(p.pid, signal.SIGTERM)  # what a farm's cancel or systemd sends: every process of the job
    _, err = p.communicate(timeout=120)
    assert p.returncode == {"ctrl-c": 130, "sigterm": 143, "sigterm-group": 143}[how], err
    _wait_for(lambda: not [c for c in tree if _alive(c)], 10.0)  # no orphan left running
    assert "run the same command again to resume" in err and "Traceback" not in err and "leaked" not in err, err
    assert _hidden(out) == []  # .batch.lock too
    done = _recorded(out)
    assert 1 <= len(done) < len(inputs)
    for f in out.glob("*.blend"):  # whatever is there is whole: it opens
        assert call_in_blender("batch_cases.contents", str(f))["materials"]
    if how != "ctrl-c":  # the run after it is the Ctrl-C case's (the same record either way)
        return
    p = _batch("convert", *inputs, "--out", out, "--workers", "2")
    n = len(inputs)
    assert p.returncode == 0 and f"{len(done)} done and unchanged, {n - len(done)} to do" in p.stderr, p.stderr
    assert len(_recorded(out)) == n


@pytest.mark.skipif(not NEWEST, reason="the batch's bookkeeping is version-independent (the scene-file compare itself runs on "
                                       "every Blender in test_scene_file.py): the newest Blender only")
def test_batch_compare_equals_the_serial_command_per_material(tmp_path, scenes):
    lib = tmp_path / "lib"
    lib.mkdir()
    shutil.copy(scenes / "scene.blend", lib / "one.blend")
    shutil.copy(scenes / "scene.glb", lib / "two.glb")
    out = tmp_path / "out"
    p = _batch("compare", lib, "--out", out, "--workers", "2", f"--job-args={COMPARE_ARGS}")
    assert p.returncode == 0, p.stderr
    assert "compare without timing" in p.stderr
    rows = _rows(out)
    files = sorted(lib.iterdir())
    serial = [subprocess.Popen([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--scene-file", str(f), "--out",
                                str(tmp_path / f"serial_{f.stem}"), *COMPARE_ARGS.split()], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for f in files]
    for f, s in zip(files, serial):  # the two serial commands side by side, as the batch ran them
        assert s.wait(timeout=600) == 0, s.stderr.read()
        want = json.loads((tmp_path / f"serial_{f.stem}" / "results.json").read_text())["per_material"]
        got = json.loads((out / f.stem / "results.json").read_text())["per_material"]
        assert got == want and set(want["exact/map"]) >= {"Material", "Floor"}
        assert rows[f.name]["detail"]["per_material"]["Floor"]["exact/map"]["levels_p99"] == \
            want["exact/map"]["Floor"]["display"]["levels_p99"]
        assert (out / f.stem / "report.html").is_file()
        mode = (out / f.stem).stat().st_mode & 0o777  # the umask's, as the serial command's folder
        assert mode == (tmp_path / f"serial_{f.stem}").stat().st_mode & 0o777 and mode & 0o055, oct(mode)
    assert (out / "library.png").is_file() and _hidden(out) == []
    report = (out / "report.md").read_text()
    assert "one.blend" in report and "two.glb" in report and "(closest; not tuned)" in report


@pytest.mark.skipif(not NEWEST, reason="process handling, version-independent: the newest Blender only")
def test_a_tasks_blender_dies_with_its_worker_even_when_silent(tmp_path, scenes):
    """batch_child's parent-death signal, apart from the pipes (a worker's death also breaks the
    pipes of a child that writes; this one writes nowhere)."""
    worker = subprocess.Popen([sys.executable, "-c", (
        "import os, subprocess, sys, time\n"
        "subprocess.Popen([sys.executable, '-m', 'perturbed_brdf.jobs.batch_child', str(os.getpid()), 'compare',\n"
        f"                  '--scene-file', {str(scenes / 'scene.blend')!r}, '--out', {str(tmp_path / 'c')!r}, '--quick',\n"
        "                  '--no-timing'], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n"
        "time.sleep(600)\n")], cwd=ROOT)
    child = _wait_for(lambda: _descendant(worker.pid, "perturbed_brdf.cli"))
    try:
        time.sleep(1.0)
        assert child.is_running()
        worker.kill()
        worker.wait()
        _wait_for(lambda: not child.is_running() or child.status() == psutil.STATUS_ZOMBIE, 1.0)
    finally:
        if child.is_running():
            child.kill()
