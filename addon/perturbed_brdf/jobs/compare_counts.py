"""Instructions per pixel sample of every row ``compare`` renders, beside the clock: one counted
process a scene (``harness.instructions.counted_variants``: one start-up and one switch of the
instrumentation for all its rows), each row's count cached by content (``harness.cache``): a count
is deterministic given the project's building sources and shaders, the counted process's own
code, Blender, Valgrind, the CPU and the row, so a warm run counts nothing.
"""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

KIND = "instructions"
#: The counted renders' map size: small, since every instruction is counted under Valgrind; the
#: count per pixel sample does not depend on it (the maps are read texel by texel, one read a sample).
MAP_SIZE = 64
#: Why ``native`` has no count where the rows render in OSL (it also cost 4 s of a 51 s counted
#: process on the disk): the report says it after the row's name.
NATIVE_NOT_COUNTED = "renders in SVM, and counts are never compared across shading systems"


def _own_sources() -> dict:
    """The counted process's scene set-up (this layer's part of what a count depends on)."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in ("compare_worker.py", "compare_counts.py"):
        h.update((here / name).read_bytes())
    return {"worker": h.hexdigest()}


def row_key(common: dict, scene: str, variant: dict, exponent: float, user_map: dict | None) -> str:
    """The cache key of one row's count: ``common`` (``key_parts``) and the row itself."""
    from ..harness import cache
    user = None
    if user_map:  # the user's map by content, not by name
        user = dict(user_map, path=Path(user_map["path"]).read_bytes())
    return cache.key({**common, "scene": scene, "variant": variant, "exponent": exponent, "user_map": user})


def key_parts(engine: str, shadows: bool, size: int) -> dict:
    """What every row's count of one run depends on besides the row."""
    from ..harness import cache, instructions
    return {"kind": f"{KIND}/1", **cache.source_parts(), **_own_sources(), **instructions.environment(),
            "engine": engine, "shadows": shadows, "size": size, "map_size": MAP_SIZE}


def count(specs, exps, variants, work: Path, *, user_map=None, engine: str = "cycles",
          shadows: bool = True, slots=None) -> dict:
    """scene -> row name -> its count (``harness.instructions.per_sample``'s record, with
    ``cached``), at each scene's first exponent (the exponent does not change a shader's work):
    from the cache where it has the row, else counted (the rows a scene lacks in one process,
    two processes at a time, or each holding one of ``slots``: ``compare`` shares them with its
    quality renders) and stored. A failed count is the row's ``error``, not stored; ``native``
    where the rows render in OSL is ``not_counted`` (``NATIVE_NOT_COUNTED``)."""
    from ..harness import cache, instructions, scenes
    from . import compare_worker
    from .runner import Progress
    size = instructions.SIZE
    common = key_parts(engine, shadows, size)
    out: dict = {s.name: {} for s in specs}
    keys, tasks, names = {}, {}, {}
    osl = scenes.osl_rows(engine)
    for s in specs:
        e0 = exps[s.name][0]
        todo = []
        for v in variants:
            if osl and v["method"] == "native":
                out[s.name][v["name"]] = {"not_counted": NATIVE_NOT_COUNTED}
                continue
            k = keys[(s.name, v["name"])] = row_key(common, s.name, v, e0, user_map)
            hit = cache.load(KIND, k)
            if hit:
                out[s.name][v["name"]] = dict(hit[1]["count"], cached=True)
            else:
                todo.append(v)
        # native takes a bounce (max_bounces 1): last, so that the other rows share one integrator
        todo.sort(key=lambda v: v["method"] == "native")
        if todo:
            tasks[s.name] = compare_worker.count_task(s.name, todo, e0, size=size, map_size=MAP_SIZE,
                                                      user_map=user_map, engine=engine, shadows=shadows)
            names[s.name] = [v["name"] for v in todo]
    cached = sum(1 for rows in out.values() for r in rows.values() if r.get("cached"))
    if cached:
        print(f"compare: {cached} rows' instruction counts from the cache", file=sys.stderr)
    if not tasks:
        return out
    if not instructions.valgrind():
        print(f"compare: {instructions.MISSING}: no counts for the other rows", file=sys.stderr)
    pg = Progress(len(tasks), f"counted ({sum(len(n) for n in names.values())} rows, callgrind)", "scenes")
    done = instructions.many_variants(tasks, names, compare_worker.COUNT_COMMAND, work=work, jobs=2,
                                      on_done=lambda k, r: pg.step(), slots=slots)
    pg.close()
    for scene, rows in done.items():
        for name, r in rows.items():
            out[scene][name] = dict(r, cached=False)
            if "per_sample" in r:
                cache.store(KIND, keys[(scene, name)], {}, {"count": r, "scene": scene, "row": name})
    return out
