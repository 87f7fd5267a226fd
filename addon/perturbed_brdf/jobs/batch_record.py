"""``DIR/batch.json``: what a batch did, per kind and input, and what it may skip next time.

Each entry holds the input's key (``batch_keys``), the size and modification time of every file
the key read, the digest of the settings, and the task's result. While a batch runs, each result
is appended to ``DIR/batch.journal.jsonl`` as one JSON line (a library of ten thousand inputs
does not rewrite the record ten thousand times); at the end the journal is folded into
``batch.json`` (written atomically) and removed. A batch killed outright leaves the journal,
and the next one reads it back: a last line cut short is ignored (that input is done again).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from ..core.io_atomic import atomic_write_text, shallow_json
from . import batch_keys
from .batch_plan import PlanError, Task

STATE_NAME = "batch.json"
JOURNAL_NAME = "batch.journal.jsonl"
STATE_FORMAT = 2  # 1: a key only, read by the client before the first task (every key differs now)


class State:
    """The record of one output folder: ``entry``, ``skip``, ``prior``, ``record``, ``compact``."""

    def __init__(self, folder: Path):
        self.path = folder / STATE_NAME
        self.journal = folder / JOURNAL_NAME
        self.notice = ""  # one line for the user about the record itself
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            data = {}
        except (OSError, ValueError) as e:
            raise PlanError(f"{self.path}: unreadable ({e}); move it away to start the batch afresh") from None
        if data.get("format") == 1:
            self.notice = f"{self.path} is from an earlier version of this tool: every input is done again"
            data = {}
        elif data and data.get("format") != STATE_FORMAT:
            raise PlanError(f"{self.path}: written by another version of this tool (format "
                            f"{data.get('format')!r}); move it away to start afresh")
        self.data = data or {"format": STATE_FORMAT, "kinds": {}}
        self._fh = None
        self._changed = bool(self.notice)  # batch.json is rewritten only when it would change
        self._replay()

    def _replay(self) -> None:
        try:
            lines = self.journal.read_text(encoding="utf-8").splitlines()
        except FileNotFoundError:
            return
        self._changed = True
        for line in lines:
            try:
                rec = json.loads(line)
                self.data["kinds"].setdefault(rec["kind"], {})[rec["src"]] = rec["entry"]
            except (ValueError, KeyError, TypeError):
                break  # a line cut short by a kill: it and anything after it are done again

    def entry(self, kind: str, src: Path) -> dict | None:
        return self.data["kinds"].get(kind, {}).get(str(src))

    def _ok(self, task: Task, settings: str) -> dict | None:
        e = self.entry(task.kind, task.src)
        return e if e and e.get("settings") == settings and (e.get("result") or {}).get("ok") else None

    def skip(self, task: Task, settings: str) -> bool:
        """Whether the task succeeded with these settings, its output is there, and no file its key
        read has changed size or modification time (nothing is read but their metadata)."""
        e = self._ok(task, settings)
        return bool(e and e.get("files") and batch_keys.unchanged(e["files"]) and task.out.exists())

    def prior(self, task: Task, settings: str) -> str | None:
        """The key of the task's last success with these settings, for the worker to compare with
        the key it reads (a touched but unchanged input is then not done again)."""
        e = self._ok(task, settings)
        return e.get("key") if e else None

    def record(self, task: Task, entry: dict) -> None:
        """Keep a task's entry (key, settings, files, result) and append it to the journal."""
        src = str(task.src)
        self._changed = True
        self.data["kinds"].setdefault(task.kind, {})[src] = entry
        if self._fh is None:
            self._fh = open(self.journal, "a", encoding="utf-8")
        self._fh.write(json.dumps({"kind": task.kind, "src": src, "entry": entry}) + "\n")
        self._fh.flush()  # the operating system has it: a killed batch loses nothing it recorded

    def compact(self) -> None:
        """Fold the journal into ``batch.json`` (atomically), then remove it."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if not self._changed:
            return
        # an input a line; a compare's infinite PSNR (identical images) as the journal writes it
        atomic_write_text(self.path, shallow_json(self.data, 3, allow_nan=True))
        try:
            os.unlink(self.journal)
        except FileNotFoundError:
            pass
