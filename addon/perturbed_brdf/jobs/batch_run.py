"""A batch's run on Dask: which tasks to do, the cluster, the progress bar, the record, the report.

Dask is imported here only (``perturbed-brdf batch``); nothing else in the project needs it.
"""
from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import socket
import sys
import time
from collections import Counter

from . import batch_plan, batch_tasks
from .batch_plan import PlanError, State, Task
from .refusal import CANCELLED, INTERRUPTED, Cancelled


def _local_cluster(workers: int, retries: int):
    """A LocalCluster of single-threaded worker processes (bpy is not thread-safe; each task
    starts its own Blender). No memory limit: a worker's Blender is a child process Dask does
    not measure, and a limit would only pause a bake of a large map."""
    import dask
    from distributed import LocalCluster
    # Ctrl-C reaches the whole process group: the workers (and their Blenders) ignore it, and
    # this process ends them (a worker's Blender dies with it, batch_child) and cleans up.
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the spawned workers
    try:
        # no pre-spawn environment: Dask's OMP_NUM_THREADS=1 and aggressive malloc trimming
        # (MALLOC_TRIM_THRESHOLD_) would reach each task's Blender (batch_tasks.child_environment)
        with dask.config.set({"distributed.scheduler.allowed-failures": retries,
                              "distributed.nanny.pre-spawn-environ": {}}):
            return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, memory_limit=0,
                                dashboard_address=":0", silence_logs=logging.ERROR)  # any free port
    finally:
        signal.signal(signal.SIGINT, old)


def check_machines(workers: dict) -> None:
    """A timed compare's guarantee: no two workers, and no two threads, on one machine (Dask's
    resources are a worker's, not a machine's, so the batch checks the hosts themselves)."""
    hosts = Counter(w.get("host") for w in workers.values())
    shared = [h for h, n in hosts.items() if n > 1]
    if shared:
        raise PlanError(f"a timed compare needs each machine to itself, and {shared[0]} runs {hosts[shared[0]]} "
                        f"workers; start one worker a machine (--nworkers 1 --nthreads 1) or pass --no-timing")
    threads = [w for w in workers.values() if w.get("nthreads", 1) > 1]
    if threads:
        raise PlanError(f"a timed compare needs single-threaded workers, and {threads[0].get('host')} has "
                        f"{threads[0]['nthreads']} threads; start it with --nthreads 1 or pass --no-timing")


class Runner:
    """One batch: ``run`` returns the exit status."""

    def __init__(self, args: argparse.Namespace, tasks: list[Task], words: list[str], state: State,
                 settings: str, timed: bool):
        self.args, self.tasks, self.words, self.state, self.timed = args, tasks, words, state, timed
        self.keys = {t.src: batch_plan.content_key(t.src, settings) for t in tasks}
        self.todo = [t for t in tasks if not state.done(t, self.keys[t.src])]
        self.results: dict = {}
        self.workers_line = ""  # what ran the tasks, for the report
        self._flushed = float("-inf")  # when batch.json was last written

    def _say(self, msg: str) -> None:
        print(f"batch: {msg}", file=sys.stderr, flush=True)

    def run(self) -> int:
        from ..reports import batch_report
        skipped = len(self.tasks) - len(self.todo)
        self._say(f"{len(self.tasks)} input(s): {skipped} done and unchanged, {len(self.todo)} to do"
                  + ("" if self.timed or self.args.kind != "compare" else "; compare without timing "
                     "(--no-timing: errors only, several at a time)"))
        for t in self.todo:
            batch_tasks.clean(t)
        t0 = time.perf_counter()
        interrupted = None  # the KeyboardInterrupt (Ctrl-C) or Cancelled (SIGTERM) that stopped it
        if self.todo:
            try:
                self._on_dask()  # a PlanError (no workers, a shared machine) refuses the batch: batch.run
            except KeyboardInterrupt as e:
                interrupted = e
            finally:
                self.state.flush()
                for t in self.todo:
                    if t.src not in self.results:
                        batch_tasks.clean(t)
        wall = time.perf_counter() - t0
        entries = [self.state.entry(t.kind, t.src) for t in self.tasks]
        report = batch_report.build(self.args.kind, [e["result"] if e else None for e in entries], self.tasks,
                                    ran=len(self.results), skipped=skipped, wall_s=wall,
                                    workers=self.workers_line, job_args=self.words)
        batch_report.write(self.state.path.parent, report)
        failed = [r for r in report["rows"] if not r["ok"] and not r.get("pending")]
        for r in failed:
            self._say(f"FAILED {r['message']}")
        pending = f", {report['pending']} not done" if report["pending"] else ""
        self._say(f"{report['ok']} of {len(self.tasks)} ok ({len(self.results)} run, {skipped} unchanged), "
                  f"{len(failed)} failed{pending}, in {wall:.0f} s; report: {self.state.path.parent / 'report.html'}")
        if interrupted is not None:
            cancelled = isinstance(interrupted, Cancelled)
            self._say(f"{'cancelled (SIGTERM)' if cancelled else 'interrupted'}: the finished inputs are recorded; "
                      f"run the same command again to resume")
            return CANCELLED if cancelled else INTERRUPTED
        return 1 if failed or report["pending"] else 0

    @contextlib.contextmanager
    def _client(self):
        from distributed import Client
        a = self.args
        if a.scheduler:
            with Client(a.scheduler, timeout="30s") as client:
                info = client.scheduler_info()["workers"]
                if not info:
                    raise PlanError(f"{a.scheduler}: the scheduler has no workers")
                if self.timed:
                    check_machines(info)
                self.workers_line = f"{len(info)} worker(s) of the cluster at {a.scheduler}"
                yield client
            return
        n = a.workers or (1 if self.timed else min(os.cpu_count() or 1, len(self.todo)))
        with _local_cluster(n, a.retries) as cluster, Client(cluster) as client:
            self.workers_line = f"a LocalCluster of {n} single-threaded worker process(es) on {socket.gethostname()}"
            yield client

    def _on_dask(self) -> None:
        from distributed import as_completed
        from tqdm import tqdm
        with self._client() as client:
            self._say(self.workers_line + (f"; dashboard {client.dashboard_link}" if self._dashboard(client) else ""))
            futures = {client.submit(batch_tasks.run, t, self.words, self.args.timeout, retries=self.args.retries,
                                     pure=False, key=f"{t.kind}-{i}-{t.stem}"): t for i, t in enumerate(self.todo)}
            bar = tqdm(total=len(futures), unit="input", file=sys.stderr, disable=self.args.quiet,
                       desc=f"batch {self.args.kind}")
            try:
                for fut in as_completed(futures):
                    t = futures[fut]
                    self._finished(t, self._result(fut, t))
                    bar.update()
                    r = self.results[t.src]
                    if not self.args.quiet:
                        bar.write(f"batch: {'ok' if r['ok'] else 'FAILED'}: {r['message']}", file=sys.stderr)
                    for w in (r.get("detail") or {}).get("warnings", ()):  # as the single bake, --quiet too
                        bar.write(f"batch: warning: {w}", file=sys.stderr)  # w names the file
            finally:
                bar.close()
                for fut in futures:
                    fut.cancel()

    @staticmethod
    def _dashboard(client) -> bool:
        try:
            import bokeh  # noqa: F401
        except ImportError:
            return False
        return bool(client.dashboard_link)

    def _result(self, fut, t: Task) -> dict:
        try:
            return fut.result()
        except Exception as e:  # noqa: BLE001 - a worker that died too often, or the machinery: the input's line
            from distributed import KilledWorker
            why = (f"its worker died {self.args.retries + 1} times running it (a crash, or out of memory)"
                   if isinstance(e, KilledWorker) else f"{type(e).__name__}: {e}")
            return {"input": str(t.src), "output": str(t.out), "ok": False, "message": f"{t.src}: {why}"}

    #: batch.json is rewritten whole: at most once a second (and at the end), so that a library
    #: of thousands of small tasks does not spend its time rewriting it; a client killed outright
    #: loses at most that second's records (those tasks are done again next run).
    FLUSH_EVERY_S = 1.0

    def _finished(self, t: Task, result: dict) -> None:
        self.results[t.src] = result
        now = time.monotonic()
        write = now - self._flushed >= self.FLUSH_EVERY_S
        self.state.record(t, self.keys[t.src], result, write=write)
        if write:
            self._flushed = now
