"""Apply the skin material to an object: the function behind the operator, the bakes and the scripts.

The material is two recorded graphs (``node_groups/skin_material.py``): its own group, rebuilt in
place whenever the plan or the lights change, and the tree around it, where the add-on keeps its
own nodes in step and leaves the user's alone.  This module inspects the scene (which lights reach
the object, what it has been baked with, what the effects plan wants), prepares what the graphs
bind (LUT images, sub-groups, lights) and applies them.

Everything is checked and computed before anything is created, and anything created is removed
again if building fails, so bad input leaves the file as it was.  Applying again rebuilds the same
material in place: no duplicate materials, groups or images, and the values the user set on the
group's inputs, the nodes they added and their links stay.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from ..core import lut as lut_core
from ..core import lut_fit
from ..core import profile as profile_core
from ..errors import SkinShadingError
from . import images, lights, nodes, surface
from . import options as options_module
from .surface import (  # noqa: F401  (re-exported: scripts and older code import them from here)
    GROUP_NODE,
    MODEL_KEY,
    SOFTENED_PREFIX,
    find_albedo_color,
    find_normal_map,
    find_specular_map,
    find_textures,
    group_node,
    is_skin,
)

MODELS = ("WRAP", "PRE_INTEGRATED", "AUTO")
#: Custom properties on the skin material.
ORIGINAL_KEY = "skin_shading_original"
REQUEST_KEY = "skin_shading_request"  # the model asked for: WRAP, PRE_INTEGRATED or AUTO
PLAN_KEY = "skin_shading_plan"  # JSON list of the plan's lines: what is simulated and why
SIGNATURE_KEY = "skin_shading_signature"
MM_PER_UNIT_KEY = "skin_shading_mm_per_unit"  # the object's scale when applied (for the Cycles radius)
#: JSON of the material's light selection settings: {"max_scattered": K, "force": {light: True/False}, "pick": light}
#: (how many lights scatter, lights forced in or out; "pick" is the panel's light picker).
LIGHTS_KEY = "skin_shading_lights"
#: JSON list of the lights the material scatters now (the selection's hysteresis reads it).
SCATTERED_KEY = "skin_shading_scattered"
OPTIONS_KEY = options_module.OPTIONS_KEY
#: Mesh attribute read for the curvature (1/mm) when present (written by the bakes).
CURVATURE_ATTRIBUTE = "skin_curvature"
#: Default skin colour when the object has no albedo texture (linear RGB).
DEFAULT_ALBEDO = (0.80, 0.56, 0.47, 1.0)
#: The AOVs the material writes (View Layer > Shader AOV), for compositing.
AOVS = ("skin_diffuse", "skin_specular")
#: Set by ``sync``'s render handlers while an animation renders (the level of detail then holds).
ANIMATION_RENDER = {"running": False}


@dataclass
class ApplyResult:
    material: bpy.types.Material  # the active slot's skin material (or the first one converted)
    group: bpy.types.ShaderNodeTree  # its shading group (Algorithm 1 or 2), instanced per light
    lut_image: bpy.types.Image | None
    light: bpy.types.Object | None  # the first light, if any
    notes: list[str] = field(default_factory=list)
    plan: object = None
    lights: list = field(default_factory=list)
    material_group: bpy.types.ShaderNodeTree | None = None  # the material's own group
    materials: list = field(default_factory=list)  # every skin material applied, by slot
    recorded: tuple = ()  # ((group graph, bound), (tree graph, bound)) it was built from


# -- checks -------------------------------------------------------------------------------------------

def _check_object(obj):
    if obj is None:
        raise SkinShadingError("No active object: select a mesh and apply the skin material again")
    if obj.type != "MESH":
        raise SkinShadingError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh: select a mesh object")
    mesh = obj.data
    if len(mesh.polygons) == 0:
        raise SkinShadingError(f"'{obj.name}' has no faces: the skin material needs a surface")
    if len(mesh.uv_layers) == 0:
        raise SkinShadingError(
            f"'{obj.name}' has no UV map: add one (UV Editing > UV > Unwrap or Smart UV Project) "
            "and apply again; the LUT and the skin textures are read through UVs"
        )
    for datablock, what in ((obj, "object"), (mesh, "mesh")):
        if datablock.library is not None:
            raise SkinShadingError(f"the {what} '{datablock.name}' is linked from {datablock.library.filepath}: "
                                   "make it local (Object > Relations > Make Local) to give it a skin material")


def _check_editable(material):
    if material is None:
        return
    if material.library is not None:
        raise SkinShadingError(
            f"the material '{material.name}' is linked from {material.library.filepath}: make it local "
            "(Object > Relations > Make Local > Materials) and apply again; a linked material cannot be changed")
    if getattr(material, "override_library", None) is not None:
        raise SkinShadingError(
            f"the material '{material.name}' is a library override: make it local (Object > Library Override > "
            "Make Local) and apply again; the skin material rebuilds nodes that an override cannot keep")


def _looks_like_skin(material) -> bool:
    """A skin material already, or a Principled BSDF with subsurface scattering (how skin is usually set up)."""
    if material is None or material.node_tree is None:
        return False
    if is_skin(material):
        return True
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED":
            weight = node.inputs.get("Subsurface Weight") or node.inputs.get("Subsurface")
            if weight is not None and (weight.is_linked or weight.default_value > 0):
                return True
    return False


def skin_slots(obj, slots="SKIN") -> list[int]:
    """The material slots to give the skin: "SKIN" (every slot whose material is skin-like, else the
    active one), "ACTIVE", "ALL", or a list of slot indices."""
    count = len(obj.material_slots)
    if count == 0:
        return [0]
    if slots == "ACTIVE":
        return [obj.active_material_index]
    if slots == "ALL":
        return list(range(count))
    if slots == "SKIN":
        found = [i for i, slot in enumerate(obj.material_slots) if _looks_like_skin(slot.material)]
        return found or [obj.active_material_index]
    try:
        chosen = sorted({int(i) for i in slots})
    except (TypeError, ValueError) as ex:
        raise SkinShadingError(f"slots must be 'SKIN', 'ACTIVE', 'ALL' or slot indices, got {slots!r}") from ex
    bad = [i for i in chosen if not 0 <= i < count]
    if bad or not chosen:
        raise SkinShadingError(f"'{obj.name}' has material slots 0-{count - 1}, not {bad or chosen}")
    return chosen


# -- LUT and profile ----------------------------------------------------------------------------------

profile_for = options_module.profile_for


def _digest(data) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def profile_digest(profile) -> str:
    return _digest(json.dumps(profile.to_dict(), sort_keys=True).encode())


def load_lut(lut_path=None, size=256, model="ring", min_radius_mm=1.0, profile=None) -> lut_core.Lut:
    """The LUT from a file (with its JSON sidecar if present) or generated for ``profile``."""
    profile = profile or profile_core.DEON_SKIN
    if lut_path is None:
        try:
            return lut_core.generate(size, size, model=model, min_radius_mm=min_radius_mm, profile=profile)
        except ValueError as ex:
            raise SkinShadingError(str(ex)) from ex
    path = Path(lut_path)
    data = images.load_lut_file(path)
    sidecar = path.with_suffix(".json")
    if sidecar.is_file():
        try:
            meta = json.loads(sidecar.read_text())
            min_radius_mm = float(meta["axes"]["min_radius_mm"])
            model = meta.get("model", model)
        except (ValueError, KeyError, TypeError) as ex:
            raise SkinShadingError(f"the LUT sidecar {sidecar} is malformed: {ex}") from ex
    height, width, _ = data.shape
    try:
        axes = lut_core.LutAxes(width, height, min_radius_mm)
    except ValueError as ex:
        raise SkinShadingError(f"{path}: {ex}") from ex
    return lut_core.Lut(data=data, axes=axes, model=model, meta={"source": str(path), "digest": _digest(data.tobytes())})


def lut_key(lut: lut_core.Lut, profile) -> str:
    """What a LUT image holds: a file's pixels (by digest) or a generated table's parameters."""
    axes = lut.axes
    if "source" in lut.meta:
        return f"file:{Path(lut.meta['source']).name}:{lut.meta['digest']}:r{axes.min_radius_mm:g}"
    return f"{lut.model}:{axes.width}x{axes.height}:r{axes.min_radius_mm:g}:{profile_digest(profile)}"


# -- the scene ----------------------------------------------------------------------------------------

def world_lights_the_scene(scene) -> bool:
    """Whether the world adds light: a non-black, non-zero Background (or any texture feeding it)."""
    world = scene.world
    if world is None:
        return False
    tree = world.node_tree if (bpy.app.version >= (5, 0, 0) or world.use_nodes) else None
    if tree is None:
        return max(world.color) > 0
    for node in tree.nodes:
        if node.type == "BACKGROUND":
            color, strength = node.inputs["Color"], node.inputs["Strength"]
            if strength.is_linked or color.is_linked:
                return True
            if strength.default_value > 0 and max(color.default_value[:3]) > 0:
                return True
    return False


def world_background(scene):
    """The name of the world's Background node when the world is one constant colour (its Color and
    Strength unlinked, feeding the World Output), else None (a texture or a node tree, no world, or 4.2's
    world without nodes): the material then reflects the world through its own nodes, driven from it."""
    world = scene.world
    tree = world.node_tree if world is not None and (bpy.app.version >= (5, 0, 0) or world.use_nodes) else None
    if tree is None:
        return None
    outputs = [n for n in tree.nodes if n.type == "OUTPUT_WORLD" and n.inputs["Surface"].is_linked]
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    if output is None:
        return None
    source = output.inputs["Surface"].links[0].from_node
    if source.type != "BACKGROUND" or source.inputs["Color"].is_linked or source.inputs["Strength"].is_linked:
        return None
    return source.name


def projected_pixels(obj, scene):
    """The object's diameter on screen in pixels from the active camera (None without a camera)."""
    camera = scene.camera
    if camera is None or camera.type != "CAMERA":
        return None
    from mathutils import Vector

    corners = [obj.matrix_world @ Vector(c) for c in obj.bound_box]
    centre = sum(corners, Vector()) / 8.0
    radius = max((c - centre).length for c in corners)
    render = scene.render
    width = render.resolution_x * render.resolution_percentage / 100.0
    height = render.resolution_y * render.resolution_percentage / 100.0
    data = camera.data
    if data.type == "ORTHO":
        return 2.0 * radius / max(data.ortho_scale, 1e-9) * max(width, height)
    to_object = camera.matrix_world.inverted() @ centre
    depth = -to_object.z  # cameras look along -Z
    if depth <= radius:
        return float(max(width, height))  # the camera is inside or right at the object: full detail
    fov = max(data.angle_x, data.angle_y) if hasattr(data, "angle_y") else data.angle
    return 2.0 * radius / (2.0 * depth * math.tan(fov / 2.0)) * max(width, height)


def _reflects(material) -> bool:
    """Whether a material reflects or refracts sharply enough for EEVEE's ray tracing to show the skin in it."""
    if material is None or material.node_tree is None or is_skin(material):
        return False
    for node in material.node_tree.nodes:
        inputs = node.inputs
        if node.type in ("BSDF_GLASS", "BSDF_REFRACTION"):
            return True
        if node.type in ("BSDF_GLOSSY", "BSDF_ANISOTROPIC") and "Roughness" in inputs:
            if inputs["Roughness"].is_linked or inputs["Roughness"].default_value <= 0.3:
                return True
        if node.type == "BSDF_PRINCIPLED":
            transmission = inputs.get("Transmission Weight") or inputs.get("Transmission")
            if transmission is not None and (transmission.is_linked or transmission.default_value > 0):
                return True
            rough = inputs["Roughness"]
            if rough.is_linked or rough.default_value <= 0.3:
                return True
    return False


def reflective_surfaces(scene, obj) -> tuple:
    """Names of visible objects (other than ``obj``) whose surfaces reflect or refract sharply."""
    found = []
    for other in scene.objects:
        if other is obj or other.type != "MESH" or other.hide_render or not other.visible_get():
            continue
        if any(_reflects(slot.material) for slot in other.material_slots):
            found.append(other.name)
    return tuple(sorted(found))


def requested_passes(scene) -> tuple:
    """The render passes of the view layers that a Blended skin would not write."""
    wanted = []
    for layer in scene.view_layers:
        if not layer.use:
            continue
        wanted += [f"the AOV {aov.name}" for aov in layer.aovs if aov.name in AOVS]
        if getattr(layer, "use_pass_normal", False):
            wanted.append("the Normal pass")
    return tuple(dict.fromkeys(wanted))


def add_aovs(view_layer) -> list[str]:
    """Add the skin's Shader AOVs (``AOVS``) to ``view_layer`` (View Layer > Shader AOV); returns those
    added.  With them, the plan renders the skin Dithered, since Blended surfaces write no passes."""
    added = []
    for name in AOVS:
        if name not in [aov.name for aov in view_layer.aovs]:
            aov = view_layer.aovs.add()
            aov.name = name
            aov.type = "COLOR"
            added.append(name)
    return added


def animation_running() -> bool:
    """Playback in the UI, or an animation render (set by ``sync``'s handlers)."""
    screen = getattr(bpy.context, "screen", None)
    return bool(ANIMATION_RENDER["running"] or (screen is not None and screen.is_animation_playing))


def describe_scene(obj, scene, scene_lights, textures, baked, curvature_per_mm, lod_pixels, material=None,
                   options=None, *, only_light=None, light_settings=None):
    """The plan's ``SceneDescription``: ``scene_lights`` are every light EEVEE renders the object with, each
    with its irradiance at the object and whether it is forced into or out of the scattering
    (``light_settings``, default the material's); ``only_light``: Scatter Only's light (its name)."""
    from ..core.effects import LightDescription, SceneDescription

    albedo_image, normal_image, specular_image = textures[:3]
    shadows_enabled = bool(getattr(scene.eevee, "use_shadows", True))
    shadow_rays = int(getattr(scene.eevee, "shadow_ray_count", 1))
    record = baked or {}
    current = None
    if is_skin(material) and material.get(MODEL_KEY) in ("WRAP", "PRE_INTEGRATED"):
        current = material[MODEL_KEY] == "PRE_INTEGRATED"
    hold = animation_running() and not (options is not None and options.lod_during_animation)
    raytracing = bool(getattr(scene.eevee, "use_raytracing", False))
    from . import transmission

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
    from ..core.effects import DEFAULT_LOD_PIXELS, plan_effects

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
    from ..core.effects import DEFAULT_MAX_SCATTERED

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


def node_count(material_or_tree) -> int:
    """The material's nodes after inlining: every node of its tree and, for each group node, the nodes of
    its group (nested groups too, once per instance), without the group nodes themselves, group inputs
    and outputs, frames and reroutes.  Roughly what EEVEE turns into shader code."""
    tree = getattr(material_or_tree, "node_tree", material_or_tree)
    if tree is None:
        return 0
    count = 0
    for node in tree.nodes:
        if node.type == "GROUP":
            count += node_count(node.node_tree) if node.node_tree is not None else 0
        elif node.type not in ("GROUP_INPUT", "GROUP_OUTPUT", "FRAME", "REROUTE"):
            count += 1
    return count


# -- options ------------------------------------------------------------------------------------------

def resolve_options(material, scene, **given) -> options_module.SkinOptions:
    """The options to build ``material`` with: what it stored (or the scene's defaults for a new skin
    material), with every option given explicitly (not None) replacing the stored one."""
    options = options_module.read(material) if is_skin(material) else None
    if options is None:
        options = options_module.from_scene(getattr(scene, "skin_shading", None))
    keep = given.pop("keep_render_passes", None)
    light = given.pop("light", None)
    for name, value in given.items():
        if value is not None:
            setattr(options, name, dict(value) if name == "overrides" else value)
    if light is not None:
        options.light = light.name
    if keep is not None:
        options.overrides = {k: v for k, v in options.overrides.items() if k != "dithered"}
        if keep:
            options.overrides["dithered"] = True
    if options.model not in MODELS:
        raise SkinShadingError(f"unknown skin model {options.model!r}: use one of {', '.join(MODELS)}")
    if options.specular not in options_module.SPECULAR_MODELS:
        raise SkinShadingError(f"unknown specular {options.specular!r}: use "
                               f"{' or '.join(options_module.SPECULAR_MODELS)}")
    if options.lut_sampling not in options_module.LUT_SAMPLINGS:
        raise SkinShadingError(f"unknown LUT sampling {options.lut_sampling!r}: use one of "
                               f"{', '.join(options_module.LUT_SAMPLINGS)}")
    return options


def _only_light(options):
    if options.light is None:
        return None
    found = bpy.data.objects.get(options.light)
    if found is None:
        return None  # the light was deleted: every light again
    if found.type != "LIGHT":
        raise SkinShadingError(f"'{found.name}' is not a light")
    return found


# -- building -----------------------------------------------------------------------------------------

class _Transaction:
    """Data-blocks created while applying: removed again if the apply fails."""

    def __init__(self):
        self.created = []

    def keep(self, datablock, existed):
        if not existed and datablock is not None:
            self.created.append(datablock)
        return datablock

    def group(self, graph, bound=None):
        had = bpy.data.node_groups.get(graph.name) is not None
        return self.keep(nodes.ensure_group(graph, bound or {}), had)

    def rollback(self):
        for datablock in reversed(self.created):
            collection = {bpy.types.Image: bpy.data.images, bpy.types.Material: bpy.data.materials}.get(
                type(datablock), bpy.data.node_groups)
            if datablock.name in collection and collection[datablock.name] == datablock:
                collection.remove(datablock)


def _normal_map_colour_space(image) -> str | None:
    """A normal map must be read as Non-Color data.  Changing an image's colour space makes Blender
    reload it, which is safe for an unmodified file but would wipe a generated or painted one: those
    are left as they are, with a note."""
    if image.colorspace_settings.is_data:
        return None
    if image.source in ("FILE", "TILED") and not image.is_dirty and image.packed_file is None:
        image.colorspace_settings.is_data = True
        return f"the normal map '{image.name}' was read as colour: its Color Space is now Non-Color"
    return (f"the normal map '{image.name}' is read as colour, not Non-Color data, so its normals are off; "
            "set its Color Space to Non-Color (its pixels are unsaved, so it was not changed here)")


def _normals_mode(plan, baked):
    if plan["channel_normals"] and baked and baked.get("normal_images"):
        return "baked"
    return "blend" if plan["channel_normals"] else "single"


def _build_groups(t, material, plan, scene_lights, scattered, lut, profile, mode, sampling="bilinear4"):
    """The sub-groups the material's group instances: shading, per-type light and mix groups.
    ``scene_lights``: the lights the group holds (``tree_lights``)."""
    owner = material.name
    bound, interfaces = {}, {}
    lut_image = None
    if plan["pre_integrated"]:
        name = nodes.owned_name("Skin LUT", owner)
        existed = bpy.data.images.get(name) is not None
        lut_image = t.keep(images.owned_lut_image(name, lut.data, lut_key(lut, profile)), existed)
        axes = lut.axes
        graph = nodes.record("PRE_INTEGRATED", {"lut_width": axes.width, "lut_height": axes.height,
                                                "min_radius_mm": axes.min_radius_mm, "normals": mode, "owner": owner,
                                                "lut_sampling": sampling, "material_instance": True,
                                                "analytic_fit": lut_fit.fit_params_for(lut, sampling)})
        bound["shading"] = t.group(graph, {"lut": lut_image})
    else:
        graph = nodes.record("WRAP", {})
        bound["shading"] = t.group(graph)
    interfaces["shading"] = graph
    for kind in sorted({ob.data.type for ob in scene_lights}):
        graph = nodes.record("LIGHT", {"light_type": kind})
        bound[f"light_{kind}"] = t.group(graph)
        interfaces[f"light_{kind}"] = graph
    eevee_lambert = plan.reads_eevee
    # The material's per-light variants: what every light shares is computed once by the material.
    graph = nodes.record("LIGHT_MIX", {"shadows": False, "eevee_lambert": eevee_lambert, "material_instance": True})
    interfaces["mix"] = graph
    mixed = [ob for ob in scene_lights if ob.name in scattered]
    if any(not _shadowed(ob, plan) for ob in mixed):  # only the groups some light uses
        bound["mix"] = t.group(graph)
    if any(_shadowed(ob, plan) for ob in mixed):
        params = {"shadows": True, "eevee_lambert": True, "material_instance": True}
        mix_bound = {}
        if plan["shadow_scatter"]:
            axes = lut_core.ShadowLutAxes()
            name = nodes.owned_name("Skin Shadow LUT", owner)
            existed = bpy.data.images.get(name) is not None
            mix_bound["shadow_lut"] = t.keep(images.owned_shadow_lut_image(name, axes, profile,
                                                                          profile_digest(profile)), existed)
            params.update(shadow_scatter=True, shadow_lut_width=axes.width, shadow_lut_height=axes.height,
                          shadow_min_mm=axes.min_width_mm, shadow_max_mm=axes.max_width_mm, owner=owner)
        graph = nodes.record("LIGHT_MIX", params)
        bound["mix_shadowed"] = t.group(graph, mix_bound)
        interfaces["mix_shadowed"] = graph
    if plan["transmission"]:  # per material: it carries the profile's Gaussians as constants
        graph = nodes.record("TRANSMISSION", {"variances_mm2": list(profile.variances_mm2),
                                              "weights_rgb": [list(row) for row in profile.weights], "owner": owner})
        bound["transmission"] = t.group(graph)
        interfaces["transmission"] = graph
    for ob in scene_lights:
        bound[f"light:{ob.name}"] = ob
        bound[f"light_data:{ob.name}"] = ob.data
    return bound, interfaces, lut_image


def _world_specular_params(plan, scene, bound):
    """What the material's own physical specular reflects of the world: {"node": its Background node} when
    the plan computes the lobes and the world lights the scene (the world bound as ``@world``), else None."""
    node = world_background(scene)
    if plan["bsdf_specular"] or not plan["world_light"] or node is None:
        return None
    bound["world"] = scene.world
    return {"node": node}


def _shadowed(light_object, plan) -> bool:
    # Forced on, every light gets a visibility probe, even one that casts no shadow (V is then 1).
    return plan["shadows"] and (lights.casts_shadow(light_object) or plan.effects["shadows"].forced)


def _tree_params(material, obj, plan, textures, baked, inner_graph, values):
    albedo_image, normal_image, specular_image, albedo_color = textures
    uv_name = obj.data.uv_layers.active.name if obj.data.uv_layers.active else obj.data.uv_layers[0].name
    seed = {"uv_map": uv_name, "albedo": albedo_image is not None, "normal": normal_image is not None,
            "specular_map": specular_image is not None,
            "specular_alpha": surface.has_meaningful_alpha(specular_image),
            "albedo_color": None if albedo_image is not None else list(albedo_color or DEFAULT_ALBEDO)}
    record = baked or {}
    baked_params = {}
    if plan["curvature_texture"] and record.get("curvature_image"):
        baked_params.update(curvature_image=True, uv_map=record["uv_map"],
                            min_radius_mm=float(record.get("min_radius_mm", 1.0)))
    elif plan["curvature_texture"] and CURVATURE_ATTRIBUTE in obj.data.attributes:
        baked_params["curvature_attribute"] = CURVATURE_ATTRIBUTE
    elif record and record.get("curvature_stats") and not plan.effects["curvature_texture"].forced:
        baked_params["curvature_constant"] = plan.curvature_per_mm  # the bake's nearly constant value
    if plan["transmission"] and record.get("thickness_image"):
        baked_params.update(thickness_image=True, thickness_uv=record.get("uv_map") or uv_name)
    if plan["channel_normals"] and record.get("normal_images"):
        _, normal_uv = find_normal_map(obj)
        baked_params.update(normal_images=True, normal_uv=normal_uv or uv_name)
    return {"seed": seed, "baked": baked_params, "interface": inner_graph, "values": values}


def _tree_bound(material, inner_tree, textures, baked):
    albedo_image, normal_image, specular_image, _ = textures
    bound = {"material_group": inner_tree, "material": material}
    for key, image in (("albedo", albedo_image), ("normal", normal_image), ("specular", specular_image)):
        if image is not None:
            bound[key] = image
    record = baked or {}
    if record.get("curvature_image"):
        bound["curvature"] = bpy.data.images[record["curvature_image"]]
    for channel, name in zip(("red", "green", "blue"), record.get("normal_images") or ()):
        bound[f"softened_{channel}"] = bpy.data.images[name]
    from .transmission import thickness_image

    if thickness_image(record) is not None:
        bound["thickness"] = thickness_image(record)
    return bound


def _apply_slot(t, obj, scene, slot_index, given, curvature_per_mm):
    """Build the skin material of one slot; returns (material, result fields, notes)."""
    slot_material = obj.material_slots[slot_index].material if slot_index < len(obj.material_slots) else None
    _check_editable(slot_material)
    light_given = {name: given.pop(name, None) for name in ("max_scattered_lights", "force_lights")}
    options = resolve_options(slot_material, scene, **given)
    light_settings = resolve_light_settings(slot_material, scene, **light_given)
    light = _only_light(options)
    curvature = constant_curvature(slot_material, curvature_per_mm)
    plan, scene_lights, textures, baked = plan_for(
        obj, scene, options.model, light, curvature, options.lod_pixels, options.overrides, material=slot_material,
        options=options, light_settings=light_settings)
    profile = profile_for(options)
    lut = None
    if plan["pre_integrated"]:
        lut = load_lut(options.lut_path, options.lut_size, options.lut_model, options.min_radius_mm, profile)
    notes = []
    scattered = set(plan.scattered)
    held = tree_lights(plan, scene_lights)
    if not scene_lights:
        notes.append("No light reaches the object: only the world lights it; add a light and apply again")
    elif light is not None and not scattered:
        notes.append(f"Scatter Only '{light.name}' does not light the object in a render (hidden, no power, or "
                     "linked away): no light scatters; the others light it through EEVEE's diffuse")
    hidden = lights.hidden_in_viewport(scene_lights)
    if hidden:
        notes.append(f"{', '.join(hidden)} hidden in the viewport but rendered: the skin counts "
                     f"{'them' if len(hidden) > 1 else 'it'}, so the viewport preview lacks that light")
    mm_per_unit, source = surface.mm_per_unit_for(obj, scene)
    size = surface.size_note(obj, mm_per_unit, source)
    if size:
        notes.append(size)

    # Everything is checked: from here the file changes.
    if is_skin(slot_material):
        material = slot_material
    else:
        material = t.keep(bpy.data.materials.new(f"{obj.name} Skin"), False)
        if bpy.app.version < (5, 0, 0):  # node trees are always on from 5.0 (use_nodes is deprecated)
            material.use_nodes = True
        material.node_tree.nodes.clear()
        material[ORIGINAL_KEY] = slot_material.name if slot_material is not None else ""
    first = group_node(material) is None
    if first and is_skin(material):  # a skin material of the layout before the group: its tree was all ours
        nodes.remove_drivers(material.node_tree)
        material.node_tree.nodes.clear()
    mode = _normals_mode(plan, baked) if plan["pre_integrated"] else "wrap"
    if textures[1] is not None:
        note = _normal_map_colour_space(textures[1])
        if note:
            notes.append(note)
    bound, interfaces, lut_image = _build_groups(t, material, plan, held, scattered, lut, profile, mode,
                                                 options.lut_sampling)
    radius_units = [float(r) / mm_per_unit for r in profile.mean_distance_mm()]
    inner_graph = nodes.record("MATERIAL", {
        "owner": material.name, "lights": [{"name": ob.name, "type": ob.data.type, "shadowed": _shadowed(ob, plan),
                                            "scatter": ob.name in scattered} for ob in held],
        "shading": "PRE_INTEGRATED" if plan["pre_integrated"] else "WRAP", "normals": mode,
        "eevee_lambert": plan.reads_eevee, "shadows": plan["shadows"],
        "shadow_scatter": plan["shadow_scatter"], "specular": options.specular, "radius_units": radius_units,
        "bsdf_specular": plan["bsdf_specular"], "world_specular": _world_specular_params(plan, scene, bound),
        "transmission": plan["transmission"], "interfaces": interfaces,
        "lut_rows": {"height": lut.axes.height, "min_radius_mm": lut.axes.min_radius_mm} if plan["pre_integrated"] else None})
    inner = t.group(inner_graph, bound)
    values = {"Curvature": curvature}
    tree_graph = nodes.record("MATERIAL", _tree_params(material, obj, plan, textures, baked, inner_graph, values),
                              builder="build_tree")
    tree_bound = _tree_bound(material, inner, textures, baked)
    nodes.reconcile(material.node_tree, tree_graph, tree_bound, first=first)
    group = group_node(material)
    if curvature_per_mm is not None and not group.inputs["Curvature"].is_linked:
        group.inputs["Curvature"].default_value = float(curvature_per_mm)  # asked for explicitly
    set_render_method(material, plan.reads_eevee, plan["dithered"])
    material[MODEL_KEY] = "PRE_INTEGRATED" if plan["pre_integrated"] else "WRAP"
    material[REQUEST_KEY] = options.model
    material[PLAN_KEY] = json.dumps(plan.lines())
    material[SIGNATURE_KEY] = scene_signature(plan, scene_lights, options)
    material[SCATTERED_KEY] = json.dumps(list(plan.scattered))
    write_light_settings(material, light_settings)
    options_module.write(material, options)
    material[MM_PER_UNIT_KEY] = mm_per_unit
    result = {"group": bound["shading"], "lut_image": lut_image, "plan": plan, "lights": list(scene_lights),
              "material_group": inner, "recorded": ((inner_graph, bound), (tree_graph, tree_bound))}
    return material, result, notes


def apply_skin_material(
    obj,
    model: str | None = "PRE_INTEGRATED",
    *,
    scene=None,
    light=None,
    lut_path=None,
    lut_size: int | None = None,
    lut_model: str | None = None,
    min_radius_mm: float | None = None,
    curvature_per_mm: float | None = None,
    overrides: dict | None = None,
    lod_pixels: float | None = None,
    keep_render_passes: bool | None = None,
    specular: str | None = None,
    profile: str | None = None,
    custom_radius_mm=None,
    lod_during_animation: bool | None = None,
    lut_sampling: str | None = None,
    slots="SKIN",
    max_scattered_lights: int | None = None,
    force_lights: dict | None = None,
) -> ApplyResult:
    """Give ``obj`` the skin material: 'PRE_INTEGRATED', 'WRAP', 'AUTO' (the plan picks by screen size),
    or None (the model the material already has).

    Every visible light that reaches the object (light linking respected) drives the material, or only
    ``light`` when given; EEVEE's shadows and the world come in through a Diffuse BSDF (see
    node_groups/skin_light_mix.py).  The effects plan (``skin_shading.core.effects``) decides what is
    simulated; ``overrides`` ({effect: True/False}) forces effects.  ``keep_render_passes`` forces
    Dithered (EEVEE's data passes, see ``set_render_method``).  ``specular``: 'PHYSICAL' (two GGX lobes
    with EEVEE's reflections) or 'PAPER' (Algorithm 2's Blinn-Phong); ``profile``: 'DEON',
    'JENSEN_SKIN1', 'JENSEN_SKIN2' or 'CUSTOM' (``custom_radius_mm``: RGB scatter distances, mm).
    ``slots``: which material slots get the skin (see ``skin_slots``).  ``max_scattered_lights`` (K, 4 by
    default): the material scatters the K strongest lights at the object (their irradiance, with 20 %
    hysteresis), the others reach it through EEVEE's own lighting; ``force_lights`` ({light name: True /
    False}) forces lights into or out of the scattering (``core.effects.select_lights``).

    Every option left None keeps what the material stored (a skin material applied again, a bake,
    a light change) or, for a new skin material, the scene's defaults (``scene.skin_shading``).
    ``curvature_per_mm`` sets the group's Curvature input (1/mm).  Reuses the albedo, normal and
    specular textures of each slot's material and the maps of the last bake.  Raises
    ``SkinShadingError`` with a message for bad input, having changed nothing.
    """
    if model is not None and model not in MODELS:
        raise SkinShadingError(f"unknown skin model {model!r}: use one of {', '.join(MODELS)}")
    _check_object(obj)
    if curvature_per_mm is not None and not (curvature_per_mm >= 0 and curvature_per_mm < float("inf")):
        raise SkinShadingError(f"curvature must be a finite value >= 0 (1/mm), got {curvature_per_mm}")
    scene = scene or bpy.context.scene
    if light is not None and light.type != "LIGHT":
        raise SkinShadingError(f"'{light.name}' is not a light")
    given = {"model": model, "light": light, "lut_path": None if lut_path is None else str(lut_path),
             "lut_size": lut_size, "lut_model": lut_model, "min_radius_mm": min_radius_mm, "overrides": overrides,
             "lod_pixels": lod_pixels, "keep_render_passes": keep_render_passes, "specular": specular,
             "profile": profile, "lod_during_animation": lod_during_animation,
             "custom_radius_mm": None if custom_radius_mm is None else tuple(float(x) for x in custom_radius_mm),
             "max_scattered_lights": max_scattered_lights, "force_lights": force_lights, "lut_sampling": lut_sampling}
    indices = skin_slots(obj, slots)
    for index in indices:  # refuse before building anything
        if index < len(obj.material_slots):
            _check_editable(obj.material_slots[index].material)
    transaction = _Transaction()
    built = []
    try:
        for index in indices:
            built.append((index, *_apply_slot(transaction, obj, scene, index, dict(given), curvature_per_mm)))
    except Exception:
        transaction.rollback()
        raise
    for index, material, _, _ in built:
        if len(obj.material_slots) == 0:
            obj.data.materials.append(material)
        elif obj.material_slots[index].material is not material:
            obj.material_slots[index].material = material
    # Evaluate the new drivers now: Blender 4.2's render depsgraph otherwise starts from the stored
    # defaults until the next scene update.
    bpy.context.view_layer.update()
    active = next((b for b in built if b[0] == obj.active_material_index), built[0])
    _, material, fields, _ = active
    notes = list(dict.fromkeys(note for b in built for note in b[3]))
    lights_used = fields["lights"]
    return ApplyResult(material, fields["group"], fields["lut_image"], lights_used[0] if lights_used else None, notes,
                       plan=fields["plan"], lights=lights_used, material_group=fields["material_group"],
                       materials=[b[1] for b in built], recorded=fields["recorded"])


def set_render_method(material, reads_eevee_lighting: bool, dithered: bool = False, *,
                      keep_render_passes: bool | None = None) -> None:
    """EEVEE's render method for the skin material.

    A material that reads EEVEE's lighting (Shader to RGB) is shaded in EEVEE's forward pipeline
    whatever its method.  Rendered Dithered it cost 1.47x a Principled BSDF's frame on llvmpipe;
    Blended with Transparency Overlap off (a depth pre-pass, then only the front-most surface is
    shaded, as for an opaque surface) 1.03-1.20x, with the same pixels (``python -m
    skin_shading bench render``, tests/test_scene_skin.py).  Blended surfaces write no render passes
    and do not show in EEVEE's ray-traced reflections, so the plan asks for Dithered (``dithered``)
    when the scene needs them.  A fully analytic material (no Shader to RGB) stays in the deferred
    pipeline: Dithered.
    """
    if keep_render_passes is not None:  # the previous release's name
        dithered = keep_render_passes
    blended = reads_eevee_lighting and not dithered
    material.surface_render_method = "BLENDED" if blended else "DITHERED"
    material.use_transparency_overlap = not blended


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


def refresh_profile(material) -> bool:
    """After a profile change: the material's LUT images and Cycles radius updated in place (no node
    changes, so EEVEE recompiles nothing).  Returns False when the material must be applied again
    (its LUT comes from a file, or it has no group yet)."""
    options = options_module.read(material)
    group = group_node(material)
    if options is None or group is None or group.node_tree is None:
        return False
    profile = profile_for(options)
    inner = group.node_tree
    if any(node.type == "GROUP" and node.name.startswith("Transmission ") for node in inner.nodes):
        return False  # the transmission group holds the profile's Gaussians as constants: rebuild
    if options.lut_sampling == "analytic":
        return False  # the closed form's coefficients are fitted to the profile's LUT: rebuild
    for node in _image_nodes(inner):
        image = node.image
        key = image.get(images.LUT_KEY, "") if image is not None else ""
        if key.startswith("shadow:"):
            images.owned_shadow_lut_image(image.name, lut_core.ShadowLutAxes(), profile, profile_digest(profile))
        elif image is not None and key and not key.startswith("file:"):
            width, height = image.size
            lut = load_lut(None, width, options.lut_model, options.min_radius_mm, profile)
            if (width, height) == (lut.axes.width, lut.axes.height):
                images.owned_lut_image(image.name, lut.data, lut_key(lut, profile))
    radius = inner.nodes.get("Profile Radius")
    mm_per_unit = float(material.get(MM_PER_UNIT_KEY, 1000.0))
    if radius is not None:
        for name, r in zip(("X", "Y", "Z"), profile.mean_distance_mm()):
            radius.inputs[name].default_value = float(r) / mm_per_unit
    return True


def _image_nodes(tree, seen=None):
    """Image Texture nodes in ``tree`` and the groups inside it."""
    seen = seen if seen is not None else set()
    if tree.as_pointer() in seen:
        return []
    seen.add(tree.as_pointer())
    found = []
    for node in tree.nodes:
        if node.type == "TEX_IMAGE":
            found.append(node)
        elif node.type == "GROUP" and node.node_tree is not None:
            found += _image_nodes(node.node_tree, seen)
    return found
