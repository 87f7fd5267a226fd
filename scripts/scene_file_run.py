"""The command line the scene-file scripts share: one argument, the scene file, and the script's
``measure(blend, work)`` run on it in a temporary folder."""
import argparse
import tempfile
from pathlib import Path


def measured(doc: str, measure) -> dict:
    """``measure``'s result for the scene file on the command line (``doc``: the script's own
    docstring, its first line the description)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("blend", help="the scene file (a .blend; examples/scene_file.py writes one)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        return measure(str(Path(a.blend).resolve()), Path(tmp))
