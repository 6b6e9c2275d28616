"""What the transmission effect reads off the scene: the baked thickness map, and where the lights are
relative to the camera, over the frames that matter.

The effects plan (``core.effects``) turns the transmission on only when some light can reach the far
side of what the camera sees.  ``view_cosines`` gives, per light, the smallest L.V at the object's
centre (L towards the light, V towards the camera) over the current frame, or, when the object, the
camera or a light moves (animation data, drivers or constraints on it or a parent, or camera markers),
over frames sampled across the scene's range: ``SAMPLED_FRAMES`` evenly spaced ones plus the
keyframes of the moving objects, at most ``MAX_FRAMES``.  The plan is decided at apply and sync,
never per frame, so an animation gets one decision for the whole shot: on when any light can reach
the far side at any sampled frame.
"""

from __future__ import annotations

import json

import bpy

from .surface import PLAN_KEY

#: Evenly spaced frames sampled across the scene's range when something moves, and the most frames
#: looked at (evenly spaced and keyframes together).
SAMPLED_FRAMES = 16
MAX_FRAMES = 32
#: The last results, by a fingerprint of everything they depend on (the sync asks again on every
#: depsgraph update in the UI; an animation is sampled again only when something changed).
_CACHE: dict = {}
_CACHE_SIZE = 32


def thickness_image(record):
    """The bake's thickness image (``record["thickness_image"]``, Non-Color: its red channel the code
    exp(-d / 4 mm), or mm for an older bake: ``thickness_encoding``) if it exists, else None."""
    name = (record or {}).get("thickness_image")
    return bpy.data.images.get(name) if isinstance(name, str) else None


#: The baked thickness image's custom property naming what its pixels hold (core.thickness.THICKNESS_ENCODING).
THICKNESS_ENCODING_KEY = "skin_shading_thickness_encoding"


def thickness_encoding(record, image=None):
    """What the thickness map holds: ``THICKNESS_ENCODING`` (the code) or None (mm: a bake from before the
    code, which stamped neither).  The image's own property wins over the record's key, since it travels
    with the pixels (an image appended or relinked without its object's record, or a record copied onto
    an object whose image is older).  Raises SkinShadingError for an encoding this version cannot read
    (a newer bake), rather than reading it as one it is not."""
    from ..core.thickness import THICKNESS_ENCODING
    from ..errors import SkinShadingError

    image = thickness_image(record) if image is None else image
    stamped = image.get(THICKNESS_ENCODING_KEY) if image is not None else None
    encoding = stamped if stamped is not None else (record or {}).get("thickness_encoding")
    if encoding not in (None, THICKNESS_ENCODING):
        raise SkinShadingError(f"the thickness map's encoding {encoding!r} is not one this version reads "
                               f"({THICKNESS_ENCODING!r}, or millimetres): bake the thickness again")
    return encoding


def current_state(material):
    """Whether ``material`` simulates the transmission now (its stored plan), or None (new, or unknown)."""
    if material is None or not material.get(PLAN_KEY):
        return None
    try:
        lines = json.loads(material[PLAN_KEY])
    except (TypeError, ValueError):
        return None
    for line in lines if isinstance(lines, list) else ():
        if isinstance(line, str) and line[3:].startswith(" transmission"):
            return line.startswith("on ")
    return None


def _moves(ob) -> bool:
    """Animation data (an action or drivers) or constraints on ``ob`` or one of its parents."""
    while ob is not None:
        data = ob.animation_data
        if data is not None and (data.action is not None or len(data.drivers) or len(data.nla_tracks)):
            return True
        if len(ob.constraints):
            return True
        ob = ob.parent
    return False


def _keyframes(objects, start, end) -> set:
    frames = set()
    for ob in objects:
        while ob is not None:
            action = ob.animation_data.action if ob.animation_data is not None else None
            for curve in _fcurves(action):
                frames.update(int(round(k.co[0])) for k in curve.keyframe_points if start <= k.co[0] <= end)
            ob = ob.parent
    return frames


def _fcurves(action):
    """An action's F-curves (5.0's layered actions keep them in channel bags)."""
    if action is None:
        return []
    curves = list(getattr(action, "fcurves", None) or [])
    for layer in getattr(action, "layers", ()):
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", ()):
                curves += list(bag.fcurves)
    return curves


def frames_to_sample(scene, objects) -> list[int]:
    """The frames to look at: the current one when nothing in ``objects`` moves, else evenly spaced frames
    across the scene's range plus the keyframes of what moves (at most ``MAX_FRAMES``)."""
    moving = [ob for ob in objects if ob is not None and _moves(ob)]
    moving_markers = any(marker.camera is not None for marker in scene.timeline_markers)
    if not moving and not moving_markers:
        return [scene.frame_current]
    start, end = scene.frame_start, max(scene.frame_end, scene.frame_start)
    count = min(SAMPLED_FRAMES, end - start + 1)
    even = {start + round(i * (end - start) / max(count - 1, 1)) for i in range(count)}
    keys = sorted(_keyframes(moving, start, end) - even)
    room = MAX_FRAMES - len(even)
    if len(keys) > room:
        keys = [keys[round(i * (len(keys) - 1) / max(room - 1, 1))] for i in range(room)] if room > 0 else []
    return sorted(even | set(keys))


def _cosines_now(obj, camera, scene_lights) -> dict:
    from mathutils import Vector

    corners = [obj.matrix_world @ Vector(c) for c in obj.bound_box]
    centre = sum(corners, Vector()) / 8.0
    if camera.data.type == "ORTHO":
        view = camera.matrix_world.to_3x3() @ Vector((0.0, 0.0, 1.0))
    else:
        view = camera.matrix_world.translation - centre
    view = view.normalized() if view.length > 1e-12 else Vector((0.0, 0.0, 1.0))
    out = {}
    for light in scene_lights:
        if light.data.type == "SUN":
            towards = light.matrix_world.to_3x3() @ Vector((0.0, 0.0, 1.0))
        else:
            towards = light.matrix_world.translation - centre
        # A light at the object's centre lights it from every side: as if straight behind.
        out[light.name] = float(towards.normalized().dot(view)) if towards.length > 1e-12 else -1.0
    return out


def _fingerprint(obj, scene, camera, scene_lights, frames):
    """What a result depends on.  Sampled over the range, an object that moves counts by its animation
    (keyframes, its parents' and its constraint targets'), not by where it is at the current frame, so
    scrubbing the timeline finds the cached result; a still one counts by its matrix."""
    sampled = frames != [scene.frame_current]

    def keys(ob):
        parts = []
        while ob is not None:
            action = ob.animation_data.action if ob.animation_data is not None else None
            parts.append((ob.name, tuple((c.data_path, c.array_index, tuple(tuple(k.co) for k in c.keyframe_points))
                                         for c in _fcurves(action))))
            for constraint in ob.constraints:
                target = getattr(constraint, "target", None)
                if target is not None:
                    parts.append((constraint.name, target.name, state(target, False)))
            ob = ob.parent
        return tuple(parts)

    def state(ob, follow=True):
        if sampled and _moves(ob):
            return (ob.name, keys(ob)) if follow else (ob.name, "moves")
        return (ob.name, tuple(tuple(round(x, 6) for x in row) for row in ob.matrix_world))

    return (scene.name, obj.name, camera.name, camera.data.type, scene.frame_start, scene.frame_end, tuple(frames),
            state(obj), state(camera), tuple(state(light) for light in scene_lights))


def view_cosines(obj, scene, scene_lights) -> tuple[dict, str]:
    """({light name: smallest L.V over the frames looked at}, which frames ("" for the current one)).
    Without an active camera: ({}, "") -- the plan then cannot tell the far side."""
    camera = scene.camera
    if camera is None or camera.type != "CAMERA" or not scene_lights:
        return {}, ""
    view_layer = getattr(bpy.context, "view_layer", None)
    if view_layer is not None and bpy.context.scene == scene:
        view_layer.update()  # a script that just moved a light: its matrix_world is stale until then
    frames = frames_to_sample(scene, [obj, camera, *scene_lights])
    key = _fingerprint(obj, scene, camera, scene_lights, frames)
    if key in _CACHE:
        return _CACHE[key]
    if frames == [scene.frame_current]:
        result = (_cosines_now(obj, camera, scene_lights), "")
    else:
        current, subframe = scene.frame_current, scene.frame_subframe
        smallest = {}
        try:
            for frame in frames:
                scene.frame_set(frame)
                camera_now = scene.camera if scene.camera is not None and scene.camera.type == "CAMERA" else camera
                for name, cos in _cosines_now(obj, camera_now, scene_lights).items():
                    smallest[name] = min(cos, smallest.get(name, cos))
        finally:
            scene.frame_set(current, subframe=subframe)
        result = (smallest, f"over {len(frames)} frames sampled in {scene.frame_start}-{scene.frame_end}")
    if len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = result
    return result


def describe(obj, scene, scene_lights, record, material) -> dict:
    """The transmission fields of the plan's ``SceneDescription``, and each light's ``view_cos``."""
    image = thickness_image(record)
    if image is None:  # the effect cannot be built: no frames to look at
        return {"fields": {"has_thickness_map": False}, "view_cos": {}}
    cosines, frames = view_cosines(obj, scene, scene_lights)
    stats = (record or {}).get("thickness_stats")
    return {"fields": {"has_thickness_map": True, "thickness_stats": stats if isinstance(stats, dict) else None,
                       "light_frames": frames, "current_transmission": current_state(material)},
            "view_cos": cosines}
