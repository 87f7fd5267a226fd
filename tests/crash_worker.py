"""A bake worker loop that dies like a native-library crash on files named ``crash*``
(spawned by tests/test_bake_inputs.py; a module of its own so the child can import it)."""
import os
import signal
from pathlib import Path

from perturbed_brdf.core.io_atomic import temp_beside
from perturbed_brdf.jobs import bake as bake_job


def serve(conn) -> None:
    while True:
        task = conn.recv()
        if task is None:
            return
        if Path(task[0]).name.startswith("crash"):
            temp_beside(Path(task[1]), ".exr")  # mid-write, as the tiled TIFF was
            os.kill(os.getpid(), signal.SIGFPE)  # what OpenImageIO did on tiled TIFFs
        conn.send(("done", bake_job._work(*task, lambda f: None)))
