"""The truth rendered in rounds against this run's rows, and kept in the cache (``harness.cache``).

Each round renders both seeds afresh at its total (``reports.truth.next_samples``); the last
round is the truth.

Runs inside a quality worker, after the rows are rendered: ``render`` one truth. A cached entry
whose key matches (``harness.digest``: the scene as built, the material, the maps' bytes, the
code and shader, the Blender version, the schedule) is the starting point: when its margin
already holds against these rows nothing is rendered; when it does not, rounds continue from
it with the next seeds, and the longer truth replaces the entry.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..core import imageio
from ..harness import cache, metrics
from ..reports import truth

KIND = "truth"
_STREAMS = ("a", "b")


def _read(path) -> np.ndarray:
    return imageio.read_image(path)[0][..., :3].astype(np.float64)


def _margin(streams, rows) -> float | None:
    img = (streams[0] + streams[1]) / 2
    return truth.assess(metrics.rmse(streams[0], streams[1]) / 2, [metrics.rmse(img, r) for r in rows])["margin"]


def schedule(samples: int, cap: int) -> dict:
    """The round schedule's parameters (part of the cache key)."""
    return {"first": min(cap, truth.FIRST_FACTOR * samples), "cap": cap, "margin": truth.TRUTH_MARGIN,
            "safety": truth.SAFETY, "seeds": "2r+1, 2r+2"}


def render(render_round: Callable[[list, int], None], key_parts: dict | None, rows: list[Path], out: Path,
           stem: str, samples: int, cap: int) -> dict:
    """The truth's entry for the report: the last round's two seeds' renders written as
    ``out/<stem>_a.exr`` and ``_b.exr``, their samples and seeds, every round's samples, and
    whether it came from the cache.
    ``render_round(renders, m)`` renders each ``(seed, path)`` at ``m`` samples; ``key_parts``
    None: no cache."""
    plan = schedule(samples, cap)
    key = cache.key(dict(key_parts, schedule=plan)) if key_parts is not None else None
    hit = cache.load(KIND, key) if key else None
    streams, n, rounds, history = None, 0, [], []
    if hit:
        folder, rec = hit
        streams, n = [_read(folder / f"{s}.exr") for s in _STREAMS], rec["samples"]
        rounds, history = list(rec["rounds"]), [tuple(h) for h in rec.get("history", [])]
    cached_rounds = len(rounds)
    row_imgs = [_read(p) for p in rows]
    while True:
        if n:
            history = [h for h in history if h[0] < n] + [(n, _margin(streams, row_imgs))]
            m = truth.next_samples(history, cap)
            if m is None:
                break
        else:
            m = plan["first"]
        # a round renders afresh at its total: one stratified render converges faster than
        # independent ones averaged (Cycles' sample patterns), so nothing is carried over
        seeds = truth.seeds_of_round(len(rounds))
        paths = [out / f"{stem}_round{len(rounds)}_seed{s}.exr" for s in seeds]
        render_round(list(zip(seeds, paths)), m)
        streams = [_read(p) for p in paths]
        for p in paths:
            p.unlink()
        n = m
        rounds.append(m)
    written = [out / f"{stem}_{s}.exr" for s in _STREAMS]
    for img, p in zip(streams, written):
        imageio.write_image(p, img.astype(np.float32))
    if key and len(rounds) > cached_rounds:
        cache.store(KIND, key, {f"{s}.exr": p for s, p in zip(_STREAMS, written)},
                    {"samples": n, "rounds": rounds, "history": history})
    return {"paths": [str(p) for p in written], "samples": n, "rounds": rounds,
            "seeds": list(truth.seeds_of_round(len(rounds) - 1)),
            "rendered_samples": sum(rounds[cached_rounds:]), "history": history,
            "cached": bool(hit), "rendered_rounds": len(rounds) - cached_rounds, "key": key}
