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

from . import batch_keys, batch_plan, batch_tasks
from .batch_plan import PlanError, Task
from .batch_record import State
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


class SchedulerLost(Exception):
    """The cluster's scheduler went away mid-batch: what is recorded stays, the rest is not done."""


class Runner:
    """One batch: ``run`` returns the exit status."""

    def __init__(self, args: argparse.Namespace, tasks: list[Task], words: list[str], state: State,
                 settings: str, timed: bool):
        self.args, self.tasks, self.words, self.state, self.timed = args, tasks, words, state, timed
        self.settings, self.digest = settings, batch_keys.digest(settings)
        self.todo = [t for t in tasks if not state.skip(t, self.digest)]  # sizes and times only
        self.results: dict = {}  # this run's, by input: done, or found unchanged by its key
        self.unchanged = 0  # of those, found unchanged (the worker read the same key)
        self.workers_line = ""  # what ran the tasks, for the report
        self.nworkers = 1  # the cluster's, once it is up (the chunks are sized by it)
        self.started = time.perf_counter()  # batch.run sets the command's own start
        #: the client's own time: before the first task went out, and recording results
        self.client = {"before_first_task_s": None, "record_s": 0.0}

    def _say(self, msg: str) -> None:
        print(f"batch: {msg}", file=sys.stderr, flush=True)

    def run(self) -> int:
        from ..reports import batch_report
        skipped = len(self.tasks) - len(self.todo)
        if self.state.notice:
            self._say(self.state.notice)
        self._say(f"{len(self.tasks)} input(s): {skipped} done and unchanged, {len(self.todo)} to do"
                  + ("" if self.timed or self.args.kind != "compare" else "; compare without timing "
                     "(--no-timing: errors only, several at a time)"))
        batch_tasks.clean_all(self.todo)
        t0 = time.perf_counter()
        interrupted = None  # the KeyboardInterrupt (Ctrl-C) or Cancelled (SIGTERM) that stopped it
        lost = None
        if self.todo:
            try:
                self._on_dask()  # a PlanError (no workers, a shared machine) refuses the batch: batch.run
            except KeyboardInterrupt as e:
                interrupted = e
            except SchedulerLost as e:
                lost = e
            finally:
                self.state.compact()
                batch_tasks.clean_all([t for t in self.todo if t.src not in self.results])
        else:
            self.state.compact()  # a journal a killed batch left
        wall = time.perf_counter() - t0
        skipped += self.unchanged
        ran = len(self.results) - self.unchanged
        entries = [self.state.entry(t.kind, t.src) for t in self.tasks]
        report = batch_report.build(self.args.kind, [e["result"] if e else None for e in entries], self.tasks,
                                    ran=ran, skipped=skipped, wall_s=wall,
                                    workers=self.workers_line, job_args=self.words)
        report["client"] = {k: v if v is None else round(v, 3) for k, v in self.client.items()}
        batch_report.write(self.state.path.parent, report)
        failed = [r for r in report["rows"] if not r["ok"] and not r.get("pending")]
        for r in failed:
            self._say(f"FAILED {r['message']}")
        pending = f", {report['pending']} not done" if report["pending"] else ""
        self._say(f"{report['ok']} of {len(self.tasks)} ok ({ran} run, {skipped} unchanged), "
                  f"{len(failed)} failed{pending}, in {wall:.0f} s; report: {self.state.path.parent / 'report.html'}")
        if lost is not None:
            self._say(f"{lost}; the finished inputs are recorded: run the same command again to resume")
            return 1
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
            with _quiet_client(), Client(a.scheduler, timeout="30s") as client:
                info = client.scheduler_info()["workers"]
                if not info:
                    raise PlanError(f"{a.scheduler}: the scheduler has no workers")
                if self.timed:
                    check_machines(info)
                self.workers_line = f"{len(info)} worker(s) of the cluster at {a.scheduler}"
                self.nworkers = len(info)
                yield client
            return
        n = a.workers or (1 if self.timed else min(os.cpu_count() or 1, len(self.todo)))
        self.nworkers = n
        with _local_cluster(n, a.retries) as cluster, Client(cluster) as client:
            self.workers_line = f"a LocalCluster of {n} single-threaded worker process(es) on {socket.gethostname()}"
            yield client

    def _submit(self, client, cancel: str) -> dict:
        """The chunks' futures: each chunk's tasks with their last successes' keys."""
        sizes = [_size(t.src) for t in self.todo]
        chunks = batch_plan.chunks(self.todo, self.nworkers, sizes)
        return {client.submit(batch_tasks.run_chunk, c, self.words, self.args.timeout, self.settings,
                              [self.state.prior(t, self.digest) for t in c], cancel, retries=self.args.retries,
                              pure=False, key=f"{self.args.kind}-{i}-{c[0].stem}"): c for i, c in enumerate(chunks)}

    def _on_dask(self) -> None:
        import uuid
        from distributed import Event, as_completed
        from tqdm import tqdm
        with contextlib.ExitStack() as quiet, self._client() as client:
            self._say(self.workers_line + (f"; dashboard {client.dashboard_link}" if self._dashboard(client) else ""))
            cancel = Event(f"perturbed-brdf-batch-cancel-{uuid.uuid4().hex}", client=client)
            futures = self._submit(client, cancel.name)
            self.client["before_first_task_s"] = time.perf_counter() - self.started
            bar = tqdm(total=len(self.todo), unit="input", file=sys.stderr, disable=self.args.quiet,
                       desc=f"batch {self.args.kind}")
            done = set()
            try:
                for fut in as_completed(futures):
                    done.add(fut)
                    self._take(fut, futures[fut], bar)
            except KeyboardInterrupt:
                # stopped (Ctrl-C, SIGTERM): distributed's log silenced until the cluster is shut
                # down; a local cluster's scheduler, closed with the client, logged a closed comm
                # as CRITICAL with its traceback (a SIGTERM to the whole group: once in five
                # suite runs), and the batch says in one line what stopped it
                quiet.enter_context(_quiet_client())
                if self.args.scheduler:  # a cluster's workers go on: stop their tasks, take what finished
                    self._stop(client, cancel, [f for f in futures if f not in done], futures, bar)
                raise
            finally:
                bar.close()
                for fut in futures:
                    fut.cancel()

    #: How long a cancelled batch waits for a cluster's running tasks to stop (they ask every
    #: batch_tasks.POLL_S and remove what they had begun).
    STOP_WAIT_S = 15.0

    def _stop(self, client, cancel, pending: list, futures: dict, bar) -> None:
        from distributed import wait
        with contextlib.suppress(Exception):  # a scheduler that is gone cannot be asked
            cancel.set()
            wait(pending, timeout=self.STOP_WAIT_S)
        for fut in pending:
            if fut.status == "finished":
                self._take(fut, futures[fut], bar)

    def _take(self, fut, chunk: list[Task], bar) -> None:
        for t, entry in zip(chunk, self._entries(fut, chunk)):
            r = entry.get("result")
            if r is not None and r.get("cancelled"):
                continue  # not done: the next run does it
            self._finished(t, entry)
            bar.update()
            r = self.results[t.src]
            if not self.args.quiet:
                bar.write(f"batch: {'ok' if r['ok'] else 'FAILED'}: {r['message']}", file=sys.stderr)
            for w in (r.get("detail") or {}).get("warnings", ()):  # as the single bake, --quiet too
                bar.write(f"batch: warning: {w}", file=sys.stderr)  # w names the file

    @staticmethod
    def _dashboard(client) -> bool:
        try:
            import bokeh  # noqa: F401
        except ImportError:
            return False
        return bool(client.dashboard_link)

    def _entries(self, fut, chunk: list[Task]) -> list[dict]:
        """The chunk's entries, or each task's failure when the chunk's worker died too often or
        the machinery failed; ``SchedulerLost`` when the scheduler went away."""
        try:
            return fut.result()
        except Exception as e:  # noqa: BLE001 - a worker that died too often, or the machinery: the inputs' lines
            from distributed import KilledWorker
            if self.args.scheduler and _lost(e, fut):
                raise SchedulerLost(f"lost the scheduler at {self.args.scheduler} ({type(e).__name__})") from None
            why = (f"its worker died {self.args.retries + 1} times running it (a crash, or out of memory)"
                   if isinstance(e, KilledWorker) else f"{type(e).__name__}: {e}")
            return [{"key": None, "files": [], "result": {"input": str(t.src), "output": str(t.out), "ok": False,
                                                         "message": f"{t.src}: {why}"}} for t in chunk]

    def _finished(self, t: Task, entry: dict) -> None:
        if entry.get("unchanged"):
            prior = self.state.entry(t.kind, t.src)
            entry = {**prior, "files": entry["files"]}  # its result stands; the new times are kept
            self.unchanged += 1
        else:
            entry = {**entry, "settings": self.digest}
        self.results[t.src] = entry["result"]
        t0 = time.perf_counter()
        self.state.record(t, entry)
        self.client["record_s"] += time.perf_counter() - t0


def _size(path) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0


def _lost(error: Exception, fut) -> bool:
    """Whether a future failed because its client lost the scheduler (the future is cancelled,
    or the connection closed), not because of its task."""
    import asyncio
    import concurrent.futures
    from distributed.comm.core import CommClosedError
    return isinstance(error, (asyncio.CancelledError, concurrent.futures.CancelledError, CommClosedError, OSError)) \
        or fut.status == "cancelled"


@contextlib.contextmanager
def _quiet_client():
    """Distributed's log silenced: a cluster client's reconnect attempts and tracebacks (a lost
    scheduler is said in one line: ``SchedulerLost``), or a local cluster's shutdown mid-batch."""
    loggers = [logging.getLogger(n) for n in ("distributed", "distributed.client", "distributed.core",
                                              "distributed.comm", "distributed.batched", "distributed.scheduler")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels):
            lg.setLevel(lv)
