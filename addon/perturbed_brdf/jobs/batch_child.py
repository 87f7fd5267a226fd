"""A batch task's own ``perturbed-brdf`` process: it dies with the Dask worker that started it.

``python -m perturbed_brdf.jobs.batch_child PARENT_PID COMMAND ARGS...`` sets Linux's
parent-death signal, then becomes ``python -m perturbed_brdf.cli COMMAND ARGS...`` (the signal
survives the exec). A worker killed in the middle of a task (out of memory, a lost machine)
must not leave its Blender writing on while Dask reruns the task elsewhere.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux: the worker's own end still stops the batch
        return
    if os.getppid() != parent:  # the worker died before the signal was set
        os._exit(1)


def main() -> None:
    _die_with_parent(int(sys.argv[1]))
    os.execv(sys.executable, [sys.executable, "-m", "perturbed_brdf.cli", *sys.argv[2:]])


if __name__ == "__main__":
    main()
