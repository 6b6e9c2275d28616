"""The effects plan of a skin material: what the scene (``scene_state``, ``lights``, ``transmission``), the
object's bake and the material's stored settings say, described for ``core.effects.plan_effects``, and the
light selection settings the material keeps (how many lights scatter, which are forced in or out).

Read by the material's builder (``material.py``), the sync (``sync.py``) and the panel; it builds nothing.
"""

from __future__ import annotations

import json

import bpy

from ..core.effects import DEFAULT_LOD_PIXELS, DEFAULT_MAX_SCATTERED, LightDescription, SceneDescription, plan_effects
from ..errors import SkinShadingError
from . import lights, nodes, surface, transmission
from .options import OPTIONS_KEY
from .scene_state import (animation_running, projected_pixels, reflective_surfaces, requested_passes,
                          world_background, world_lights_the_scene)
from .surface import MODEL_KEY, find_albedo_color, find_specular_map, find_textures, group_node, is_skin

#: Custom properties on the skin material: JSON of the material's light selection settings: {"max_scattered": K, "force": {light: True/False}, "pick": light}
#: (how many lights scatter, lights forced in or out; "pick" is the panel's light picker).
LIGHTS_KEY = "skin_shading_lights"
#: JSON list of the lights the material scatters now (the selection's hysteresis reads it).
SCATTERED_KEY = "skin_shading_scattered"
#: Mesh attribute read for the curvature (1/mm) when present (written by the bakes).
CURVATURE_ATTRIBUTE = "skin_curvature"


def describe_scene(obj, scene, scene_lights, textures, baked, curvature_per_mm, lod_pixels, material=None,
                   options=None, *, only_light=None, light_settings=None):
    """The plan's ``SceneDescription``: ``scene_lights`` are every light EEVEE renders the object with, each
    with its irradiance at the object and whether it is forced into or out of the scattering
    (``light_settings``, default the material's); ``only_light``: Scatter Only's light (its name)."""
    albedo_image, normal_image, specular_image = textures[:3]
    shadows_enabled = bool(getattr(scene.eevee, "use_shadows", True))
    shadow_rays = int(getattr(scene.eevee, "shadow_ray_count", 1))
    record = baked or {}
    current = None
    if is_skin(material) and material.get(MODEL_KEY) in ("WRAP", "PRE_INTEGRATED"):
        current = material[MODEL_KEY] == "PRE_INTEGRATED"
    hold = animation_running() and not (options is not None and options.lod_during_animation)
    raytracing = bool(getattr(scene.eevee, "use_raytracing", False))
    seen = transmission.describe(obj, scene, scene_lights, record, material)  # the thickness map, L.V per light
    settings = light_settings if light_settings is not None else stored_light_settings(material, scene)
    view_layer = getattr(bpy.context, "view_layer", None)
    if scene_lights and view_layer is not None and bpy.context.scene == scene:
        view_layer.update()  # a script that just moved a light: its matrix_world is stale until then
    sphere = lights.bounding_sphere(obj)
    return SceneDescription(
        lights=tuple(LightDescription(ob.name, ob.data.type, lights.casts_shadow(ob), seen["view_cos"].get(ob.name),
                                      irradiance=lights.irradiance_at(ob, obj, sphere),
                                      force=settings["force"].get(ob.name))
                     for ob in scene_lights),
        max_scattered=settings["max_scattered"],
        current_scattered=current_scattered(material),
        only_light=only_light,
        shadows_enabled=shadows_enabled,
        shadow_rays=shadow_rays,
        has_normal_map=normal_image is not None,
        has_baked_normals=bool(record.get("normal_images")),
        has_specular_map=specular_image is not None,
        has_curvature_map=bool(record.get("curvature_image")) or CURVATURE_ATTRIBUTE in obj.data.attributes,
        curvature_stats=record.get("curvature_stats"),
        constant_curvature_per_mm=curvature_per_mm,
        world_light=world_lights_the_scene(scene),
        projected_pixels=projected_pixels(obj, scene),
        lod_pixels=lod_pixels,
        current_pre_integrated=current,
        hold_lod=hold,
        specular_map_alpha=surface.has_meaningful_alpha(specular_image),
        raytracing=raytracing,
        reflective_surfaces=reflective_surfaces(scene, obj) if raytracing else (),
        passes=requested_passes(scene),
        bsdf_specular=options is not None and options.specular == "PHYSICAL",
        world_uniform=world_background(scene) is not None,
        **seen["fields"],
    )


def _slot_textures(material):
    albedo_image, normal_image = find_textures(material)
    return albedo_image, normal_image, find_specular_map(material), find_albedo_color(material)


def constant_curvature(material, curvature_per_mm):
    """The constant curvature the group uses: the value asked for, else the group's, else 0.1 /mm."""
    if curvature_per_mm is not None:
        return float(curvature_per_mm)
    group = group_node(material)
    curvature = group.inputs.get("Curvature") if group is not None else None
    if curvature is not None and not curvature.is_linked:
        return float(curvature.default_value)
    stored = _stored(material).get("curvature_per_mm")  # the layout before the group kept it here
    return float(stored) if stored is not None else 0.1


def _stored(material) -> dict:
    try:
        data = json.loads(material.get(OPTIONS_KEY, "{}")) if material is not None else {}
    except (TypeError, ValueError):
        data = {}
    return data if isinstance(data, dict) else {}


def plan_for(obj, scene, model="PRE_INTEGRATED", light=None, curvature_per_mm=0.1, lod_pixels=None, overrides=None,
             *, material=None, options=None, light_settings=None):
    """(plan, lights, textures, baked record) for ``obj`` (its ``material``, default the active one) in
    ``scene``: what apply_skin_material would build.  ``lights`` are all the lights EEVEE renders the
    object with; the plan scatters the strongest few at the object (``plan.scattered``: the material's
    ``light_settings``, see ``stored_light_settings``), or only ``light`` (Scatter Only)."""
    overrides = dict(overrides or {})
    if model not in (None, "AUTO"):
        overrides["pre_integrated"] = model == "PRE_INTEGRATED"
    current = obj.active_material if material is None else material
    textures = _slot_textures(current)
    baked = surface.baked_record(obj)
    scene_lights = lights.lights_reaching(scene, obj)
    description = describe_scene(obj, scene, scene_lights, textures, baked,
                                 0.1 if curvature_per_mm is None else curvature_per_mm,
                                 DEFAULT_LOD_PIXELS if lod_pixels is None else lod_pixels, current, options,
                                 only_light=None if light is None else light.name, light_settings=light_settings)
    try:
        plan = plan_effects(description, overrides)
    except ValueError as ex:
        raise SkinShadingError(str(ex)) from ex
    return plan, scene_lights, textures, baked


def scattered_lights(scene_lights, light=None, plan=None) -> list:
    """The lights the material scatters: ``plan.scattered`` (the strongest few, see
    ``core.effects.select_lights``), else all; only ``light`` (Scatter Only) when given (none when it does
    not render)."""
    if light is not None:
        return [ob for ob in scene_lights if ob == light]
    if plan is not None:
        return [ob for ob in scene_lights if ob.name in plan.scattered]
    return list(scene_lights)


def tree_lights(plan, scene_lights) -> list:
    """The lights the material's group holds: those it scatters, and with the shadows every other light EEVEE
    renders too, for the visibility estimate (its sums must hold the same lights as EEVEE's lighting S).
    Without the shadows a light that does not scatter needs no node: S brings it."""
    scattered = set(plan.scattered)
    return [ob for ob in scene_lights if ob.name in scattered or plan["shadows"]]


def stored_light_settings(material, scene=None) -> dict:
    """The material's light selection settings (``LIGHTS_KEY``): {"max_scattered": K, "force": {light name:
    True (always scattered) / False (never)}, "pick": the panel's picked light}.  A material without them
    (a new one, or one of an earlier release) takes K from the scene's default (``scene.skin_shading``),
    else ``core.effects.DEFAULT_MAX_SCATTERED``."""
    data = {}
    if material is not None and is_skin(material) and material.get(LIGHTS_KEY):
        try:
            data = json.loads(material[LIGHTS_KEY])
        except (TypeError, ValueError):
            data = {}
    data = data if isinstance(data, dict) else {}
    default = getattr(getattr(scene, "skin_shading", None), "max_scattered_lights", DEFAULT_MAX_SCATTERED)
    try:
        limit = max(int(data.get("max_scattered", default)), 0)
    except (TypeError, ValueError):
        limit = int(default)
    force = data.get("force") if isinstance(data.get("force"), dict) else {}
    return {"max_scattered": limit, "force": {str(k): bool(v) for k, v in force.items() if v is not None},
            "pick": str(data.get("pick") or "")}


def write_light_settings(material, settings) -> None:
    material[LIGHTS_KEY] = json.dumps({"max_scattered": int(settings["max_scattered"]),
                                       "force": dict(sorted(settings["force"].items())),
                                       "pick": settings.get("pick", "")}, sort_keys=True)


def current_scattered(material):
    """The lights ``material`` scatters now (``SCATTERED_KEY``; a material of an earlier release: its
    Shading groups), or None for a new material."""
    if material is None or not is_skin(material):
        return None
    if material.get(SCATTERED_KEY):
        try:
            names = json.loads(material[SCATTERED_KEY])
            return tuple(str(n) for n in names) if isinstance(names, list) else None
        except (TypeError, ValueError):
            return None
    group = group_node(material)
    if group is None or group.node_tree is None:
        return None
    return tuple(n.name[len("Shading "):] for n in group.node_tree.nodes
                 if n.type == "GROUP" and n.name.startswith("Shading "))


def resolve_light_settings(material, scene, max_scattered_lights=None, force_lights=None) -> dict:
    """The light selection settings to build ``material`` with: what it stored (or the scene's default K),
    with ``max_scattered_lights`` and ``force_lights`` ({light name: True / False / None}, replacing the
    stored forces; None drops one) when given."""
    settings = stored_light_settings(material, scene)
    if max_scattered_lights is not None:
        try:
            limit = int(max_scattered_lights)
        except (TypeError, ValueError) as ex:
            raise SkinShadingError(f"max_scattered_lights must be a whole number >= 0, "
                                   f"got {max_scattered_lights!r}") from ex
        if limit < 0 or limit != max_scattered_lights:
            raise SkinShadingError(f"max_scattered_lights must be a whole number >= 0, got {max_scattered_lights!r}")
        settings["max_scattered"] = limit
    if force_lights is not None:
        if not isinstance(force_lights, dict):
            raise SkinShadingError(f"force_lights must be a dict {{light name: True/False/None}}, "
                                   f"got {force_lights!r}")
        settings["force"] = {str(getattr(k, "name", k)): bool(v) for k, v in force_lights.items() if v is not None}
    return settings


def scene_signature(plan, scene_lights, options=None) -> str:
    """Changes whenever the material's nodes would: the plan (which lights scatter included), the lights the
    group holds (name, type, shadow: ``tree_lights``), the options.  A light that neither scatters nor enters
    the visibility changes nothing: adding, removing or re-linking it rebuilds nothing."""
    light_part = ";".join(f"{ob.name}:{ob.data.type}:{int(lights.casts_shadow(ob))}"
                          for ob in tree_lights(plan, scene_lights))
    option_part = options.to_json() if options is not None else ""
    # The definitions' versions: a file built by an earlier release is rebuilt by the next sync.
    versions = ",".join(f"{kind}{nodes.definition(kind)['VERSION']}" for kind in sorted(nodes.DEFINITIONS))
    return f"{plan.signature()}|{light_part}|{option_part}|{versions}"
