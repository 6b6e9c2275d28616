"""Apply the skin material to an object: the function behind the operator, the bakes and the scripts.

The material is two recorded graphs (``node_groups/skin_material.py``): its own group, rebuilt in
place whenever the plan or the lights change, and the tree around it, where the add-on keeps its
own nodes in step and leaves the user's alone.  This module prepares what the graphs bind (LUT
images, sub-groups, lights) and applies them.  What it reads comes from its neighbours: the scene
(world, size on screen, reflections, passes, animation) from ``scene_state``, the lights that reach
the object from ``lights``, the effects plan and the material's light settings from ``plan``, the
object's textures, bake and whether it can take the material from ``surface``, the LUTs from ``images``.
Their public names are re-exported here, where scripts and older code import them from.

Everything is checked and computed before anything is created, and anything created is removed
again if building fails, so bad input leaves the file as it was.  Applying again rebuilds the same
material in place: no duplicate materials, groups or images, and the values the user set on the
group's inputs, the nodes they added and their links stay.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import bpy

from ..core import lut as lut_core
from ..core import lut_fit
from ..errors import SkinShadingError
from . import images, lights, nodes, surface
from . import options as options_module
# The names below are used here and re-exported (noqa: F401): scripts and older code import them from here.
from .images import _digest, _image_nodes, load_lut, lut_key, profile_digest, refresh_profile  # noqa: F401
from .nodes import node_count  # noqa: F401
from .plan import (  # noqa: F401
    CURVATURE_ATTRIBUTE,
    LIGHTS_KEY,
    SCATTERED_KEY,
    _slot_textures,
    _stored,
    constant_curvature,
    current_scattered,
    describe_scene,
    plan_for,
    resolve_light_settings,
    scattered_lights,
    scene_signature,
    stored_light_settings,
    tree_lights,
    write_light_settings,
)
from .scene_state import (  # noqa: F401
    ANIMATION_RENDER,
    AOVS,
    _reflects,
    add_aovs,
    animation_running,
    projected_pixels,
    reflective_surfaces,
    requested_passes,
    world_background,
    world_lights_the_scene,
)
from .surface import (  # noqa: F401
    GROUP_NODE,
    MODEL_KEY,
    PLAN_KEY,
    SOFTENED_PREFIX,
    _check_editable,
    _check_object,
    _looks_like_skin,
    _normal_map_colour_space,
    find_albedo_color,
    find_normal_map,
    find_specular_map,
    find_textures,
    group_node,
    is_skin,
    skin_slots,
)
from .transmission import thickness_image

MODELS = ("WRAP", "PRE_INTEGRATED", "AUTO")
#: Custom properties on the skin material (``surface.MODEL_KEY``: the model it renders; ``PLAN_KEY``: its
#: plan's lines; ``plan.LIGHTS_KEY``, ``plan.SCATTERED_KEY``: its light selection).
ORIGINAL_KEY = "skin_shading_original"
REQUEST_KEY = "skin_shading_request"  # the model asked for: WRAP, PRE_INTEGRATED or AUTO
SIGNATURE_KEY = "skin_shading_signature"
MM_PER_UNIT_KEY = surface.MATERIAL_MM_PER_UNIT_KEY  # the object's scale when applied (for the Cycles radius)
OPTIONS_KEY = options_module.OPTIONS_KEY
#: Default skin colour when the object has no albedo texture (linear RGB).
DEFAULT_ALBEDO = (0.80, 0.56, 0.47, 1.0)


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


profile_for = options_module.profile_for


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
    if plan["transmission"]:  # per material: it carries the profile's mean distances as constants
        from ..core import transmission as transmission_core

        graph = nodes.record("TRANSMISSION", {
            "mean_distance_mm": [float(v) for v in profile.mean_distance_mm()],
            "fits": {k: list(v) for k, v in transmission_core.TAIL_FITS.items()},
            "albedo_range": [transmission_core.TAIL_ALBEDO_MIN, transmission_core.TAIL_ALBEDO_MAX],
            "code_mm": transmission_core.THICKNESS_CODE_MM, "owner": owner})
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
        # The map's encoding (its image's stamp, else the record's): none means an older bake holding d in
        # mm (read, then encoded in the shader).
        from ..core.thickness import THICKNESS_CODE_MM, NO_HIT_MM
        from .transmission import thickness_encoding

        encoding = thickness_encoding(record)
        baked_params.update(thickness_image=True, thickness_uv=record.get("uv_map") or uv_name,
                            thickness_encoding="code" if encoding else "mm", thickness_code_mm=THICKNESS_CODE_MM,
                            thickness_no_hit_mm=NO_HIT_MM)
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
    if not first:
        _drop_mirrored_base_color(material)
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


def _drop_mirrored_base_color(material) -> None:
    """Before MATERIAL version 5 the Cycles BSDF's Base Color was linked to whatever fed the group's Albedo
    (a mirror of it, unclamped); from 5 it reads the group's clamped Cycles Base Color.  The old link is the
    add-on's, not the user's: it goes, so that the rebuild links the new one (reconcile keeps any link into a
    managed node that does not come from a managed node).  A link of the user's own, from anything but the
    Albedo's source, stays."""
    tree = material.node_tree
    group = group_node(material)
    cycles = tree.nodes.get("Skin Cycles")
    if group is None or cycles is None or cycles.type != "BSDF_PRINCIPLED" or "Albedo" not in group.inputs:
        return
    base, albedo = cycles.inputs["Base Color"], group.inputs["Albedo"]
    if base.is_linked and albedo.is_linked and base.links[0].from_socket == albedo.links[0].from_socket:
        tree.links.remove(base.links[0])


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
