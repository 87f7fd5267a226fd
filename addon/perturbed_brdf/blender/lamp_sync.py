"""Keeps wired materials in step with their lamps.

The drivers follow what a lamp's numbers do (moved, turned, energy, colour, spot cone,
exposure, Cast Shadow, hidden for render) and the plain world's colour and strength. What
changes the wiring itself (a lamp deleted, its type changed, its colour temperature switched,
a shadow caster added to a scene that had none, a rename the record should name, the world
turning plain or not, or another world) re-wires the material here, from a depsgraph handler
while the add-on is enabled and when a file loads. ``sync(scene)`` does the same for scripts
that edit a scene with the add-on disabled, before they render.
"""
from __future__ import annotations

import json

import bpy
from bpy.app.handlers import persistent

from . import material, wiring

_busy = False


def stale(mat, scene, casters: bool | None = None) -> tuple[list, list[str]] | None:
    """(the lamps still there, the names of those gone) when ``mat``'s wiring no longer fits
    its lamps, else None. ``casters``: whether ``scene`` has shadow casters (computed if None)."""
    rec = json.loads(mat[material.RECORD]) if material.RECORD in mat else {}
    state = rec.get("lighting", {}).get("state")
    if state is None or mat.node_tree is None:
        return None
    found = wiring.wired_lamps(mat)
    if casters is None:
        casters = wiring.has_shadow_casters(scene)
    light = rec["lighting"]
    world_same = wiring.world_state(scene, light.get("world_ambient", True)) == light.get("world", "")
    if [wiring.lamp_state(o, casters) for o in found] == state and world_same:
        return None
    alive = [o for o in found if wiring.lamp_state(o, casters) != [None]]
    gone = [n for n, o in zip(rec.get("lamps", []), found) if o not in alive]
    return alive, gone


#: material name -> (its record as last checked, the lamp objects its drivers read, the state,
#: world and world-ambient choice it records): what lets an update check a wiring without
#: reading drivers or parsing JSON
_seen: dict[str, tuple[str, list, list, str, bool]] = {}


def _unchanged(mat, scene, casters: bool) -> bool:
    """The fast check: the wiring still fits its lamps, judged from the lamps read off the
    drivers last time (a freed lamp's Python object raises ReferenceError)."""
    seen = _seen.get(mat.name)
    if seen is None or seen[0] != mat[material.RECORD]:
        return False
    _, found, state, world, world_ambient = seen
    try:
        now = [wiring.lamp_state(o, casters) for o in found]
    except ReferenceError:  # a lamp was freed (or an undo replaced every ID)
        return False
    return now == state and wiring.world_state(scene, world_ambient) == world


def _remember(mat, refused_at: bool | None = None) -> None:
    """What ``_unchanged`` compares with next time: the wiring's record, or where a re-wiring was
    refused (``refused_at``: the casters then), the lamps' state as they are now."""
    rec = mat[material.RECORD]
    light = json.loads(rec).get("lighting", {})
    if light.get("state") is None or mat.node_tree is None:
        _seen.pop(mat.name, None)
        return
    found = wiring.wired_lamps(mat)
    state = light["state"] if refused_at is None else [wiring.lamp_state(o, refused_at) for o in found]
    _seen[mat.name] = (rec, found, state, light.get("world", ""), light.get("world_ambient", True))


def sync(scene=None) -> list[str]:
    """Re-wire every Perturbed BRDF material whose lamps changed; returns one line per change."""
    global _busy
    if _busy:
        return []
    # cheap when nothing is wired: this runs after every depsgraph update (a drag, a frame)
    wired = [m for m in bpy.data.materials if material.RECORD in m]
    if not wired:
        return []
    scene = scene or bpy.context.scene
    _busy = True
    lines = []
    try:
        casters = wiring.has_shadow_casters(scene)
        for mat in wired:
            if _unchanged(mat, scene, casters):
                continue
            change = stale(mat, scene, casters)
            if change is not None:
                alive, gone = change
                try:
                    wiring.unwire_or_wire(mat, alive, scene=scene)
                except ValueError as e:  # a lamp the wiring refuses (light linking): kept as it was,
                    lines.append(f"{mat.name}: not re-wired: {e}")  # and not retried until the next change
                    _remember(mat, casters)
                    continue
                lines.append(f"{mat.name}: re-wired {', '.join(o.name for o in alive) or 'no lamp'}"
                             + (f"; gone: {', '.join(gone)}" if gone else ""))
            _remember(mat)
    finally:
        _busy = False
    for line in lines:
        print(f"Perturbed BRDF: {line}")
    return lines


#: The datablock types whose change can make a wiring stale; an update that touched none of
#: them (a material or node edit, an image) is not looked at.
_WATCHED = ("OBJECT", "LIGHT", "WORLD", "SCENE", "COLLECTION")


@persistent
def _on_update(scene, depsgraph=None):
    if depsgraph is None or any(depsgraph.id_type_updated(t) for t in _WATCHED):
        sync(scene)


@persistent
def _on_load(*_args):
    _seen.clear()
    if bpy.context.scene is not None:
        sync(bpy.context.scene)


@persistent
def _forget(*_args):
    _seen.clear()  # an undo or redo may have replaced the IDs the fast check holds


_HANDLERS = (("depsgraph_update_post", _on_update), ("load_post", _on_load), ("undo_post", _forget),
             ("redo_post", _forget))


def register() -> None:
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        if fn not in lst:
            lst.append(fn)


def unregister() -> None:
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        while fn in lst:
            lst.remove(fn)
    _seen.clear()
