"""Keep skin materials in step with the scene: lights added, removed, hidden or re-linked, the camera moved.

``sync_scene`` re-plans every skin material of the scene and rebuilds those whose plan or light
set changed (the stored signature differs), with the options they were applied with.  The
"Sync Lights" operator calls it; so does a ``depsgraph_update_post`` handler (in the UI, through
a timer) when lights, objects or cameras change.  Light positions, colours, power and cones need no sync: drivers
follow them.
"""

from __future__ import annotations

import json

import bpy
from bpy.app.handlers import persistent

from ..errors import SkinShadingError
from . import material as material_module

_busy = False


def _options(material):
    try:
        return json.loads(material.get(material_module.OPTIONS_KEY, "{}"))
    except (TypeError, ValueError):
        return {}


def skin_objects(scene):
    for obj in scene.objects:
        if obj.type != "MESH":
            continue
        material = obj.active_material
        if material is not None and material.get(material_module.MODEL_KEY):
            yield obj, material


def sync_scene(scene) -> list[str]:
    """Rebuild the skin materials of ``scene`` whose plan or lights changed; returns their names."""
    rebuilt = []
    done = set()
    for obj, material in list(skin_objects(scene)):
        if material.name in done:
            continue
        options = _options(material)
        light = bpy.data.objects.get(options["light"]) if options.get("light") else None
        kwargs = {k: options[k] for k in ("lut_size", "lut_model", "min_radius_mm", "curvature_per_mm", "lod_pixels",
                                       "keep_render_passes") if k in options}
        model = options.get("model", material.get(material_module.REQUEST_KEY, "PRE_INTEGRATED"))
        try:
            plan, lights, _, _ = material_module.plan_for(
                obj, scene, model, light, kwargs.get("curvature_per_mm", 0.1), kwargs.get("lod_pixels"),
                options.get("overrides"))
        except SkinShadingError:
            continue
        if material_module.scene_signature(plan, lights) == material.get(material_module.SIGNATURE_KEY):
            continue
        material_module.apply_skin_material(obj, model, scene=scene, light=light, overrides=options.get("overrides"),
                                            **kwargs)
        rebuilt.append(material.name)
        done.add(material.name)
    return rebuilt


def _deferred_sync():
    global _busy
    _busy = True
    try:
        scene = bpy.context.scene
        if scene is not None:
            sync_scene(scene)
    except Exception as ex:  # a timer must never break the user's session
        print(f"skin_shading: light sync failed: {ex}")
    finally:
        _busy = False
    return None  # run once


@persistent
def on_depsgraph_update(scene, depsgraph):
    """In the UI, sync after lights, objects, collections or cameras change.

    The rebuild runs from a timer, outside the depsgraph evaluation.  Background sessions
    (scripts, pipelines) have no event loop: they call ``sync_scene`` or the operator.
    """
    if _busy or bpy.app.background:
        return
    if not any(depsgraph.id_type_updated(kind) for kind in ("LIGHT", "OBJECT", "COLLECTION", "CAMERA")):
        return
    if not bpy.app.timers.is_registered(_deferred_sync):
        bpy.app.timers.register(_deferred_sync, first_interval=0.0)


def register_handler():
    if on_depsgraph_update not in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.append(on_depsgraph_update)


def unregister_handler():
    while on_depsgraph_update in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(on_depsgraph_update)
    if bpy.app.timers.is_registered(_deferred_sync):
        bpy.app.timers.unregister(_deferred_sync)
