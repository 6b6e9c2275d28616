"""Apply the skin material to an object: the function behind the operator and the scripts.

Everything is checked before anything is created, and anything created is
removed again if building fails, so bad input leaves the file as it was.
Applying again rebuilds the same material in place: no duplicate materials,
groups or images.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from ..core import lut as lut_core
from ..errors import SkinShadingError
from . import images, lights, nodes

MODELS = ("WRAP", "PRE_INTEGRATED", "AUTO")
#: Custom properties on the skin material.
MODEL_KEY = "skin_shading_model"
ORIGINAL_KEY = "skin_shading_original"
REQUEST_KEY = "skin_shading_request"  # the model asked for: WRAP, PRE_INTEGRATED or AUTO
PLAN_KEY = "skin_shading_plan"  # JSON list of the plan's lines: what is simulated and why
OVERRIDES_KEY = "skin_shading_overrides"
SIGNATURE_KEY = "skin_shading_signature"
OPTIONS_KEY = "skin_shading_options"  # JSON of the apply options, so a sync can re-apply the same
#: The green channel's blend towards the smooth normal; its normal is the one EEVEE lights.
GREEN_SOFTENING = 0.22
#: Mesh attribute read for the curvature (1/mm) when present (written by the bakes).
CURVATURE_ATTRIBUTE = "skin_curvature"
#: Name prefix of the material's nodes for the baked per-channel normal maps.
SOFTENED_PREFIX = "Skin Softened "
#: Default skin colour when the object has no albedo texture (linear RGB).
DEFAULT_ALBEDO = (0.80, 0.56, 0.47, 1.0)


@dataclass
class ApplyResult:
    material: bpy.types.Material
    group: bpy.types.ShaderNodeTree  # the shading group (Algorithm 1 or 2) instanced per light
    lut_image: bpy.types.Image | None
    light: bpy.types.Object | None  # the first light, if any
    notes: list[str] = field(default_factory=list)
    plan: object = None
    lights: list = field(default_factory=list)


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


def _linked_image(socket, depth=3):
    """The image of an Image Texture node feeding ``socket`` (through a few nodes), or None."""
    if depth == 0 or not socket.is_linked:
        return None
    node = socket.links[0].from_node
    if node.type == "TEX_IMAGE":
        return node.image
    for sub in node.inputs:
        found = _linked_image(sub, depth - 1)
        if found is not None:
            return found
    return None


def find_normal_map(obj):
    """(normal map image, UV map name) used by ``obj``'s active material, or (None, None)."""
    material = obj.active_material
    if material is None or material.node_tree is None:
        return None, None
    # The detailed map first: the skin material's own node, not the softened per-channel ones.
    ordered = sorted(material.node_tree.nodes, key=lambda n: n.name != "Skin Normal Map")
    for node in ordered:
        if node.name.startswith(SOFTENED_PREFIX):
            continue
        if node.type == "NORMAL_MAP" and node.space == "TANGENT":
            image = _linked_image(node.inputs["Color"], depth=1)
            if image is not None:
                uv_name = node.uv_map or (obj.data.uv_layers.active.name if obj.data.uv_layers.active else None)
                return image, uv_name
    return None, None


def find_textures(material):
    """(albedo image, normal map image) already used by ``material``; either may be None."""
    if material is None or material.node_tree is None:
        return None, None
    tree = material.node_tree
    if material.get(MODEL_KEY):
        albedo = tree.nodes.get("Skin Albedo")
        normal = tree.nodes.get("Skin Normal Texture")
        return (albedo.image if albedo is not None and albedo.type == "TEX_IMAGE" else None,
                normal.image if normal is not None else None)
    albedo = normal = None
    for node in tree.nodes:
        if node.type != "BSDF_PRINCIPLED":
            continue
        albedo = albedo or _linked_image(node.inputs["Base Color"], depth=2)
        normal_socket = node.inputs["Normal"]
        if normal is None and normal_socket.is_linked and normal_socket.links[0].from_node.type == "NORMAL_MAP":
            normal = _linked_image(normal_socket.links[0].from_node.inputs["Color"], depth=1)
    return albedo, normal


def load_lut(lut_path=None, size=256, model="ring", min_radius_mm=1.0) -> lut_core.Lut:
    """The LUT from a file (with its JSON sidecar if present) or generated."""
    if lut_path is None:
        try:
            return lut_core.generate(size, size, model=model, min_radius_mm=min_radius_mm)
        except ValueError as ex:
            raise SkinShadingError(str(ex)) from ex
    path = Path(lut_path)
    data = images.load_lut_file(path)
    sidecar = path.with_suffix(".json")
    meta = {}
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
    return lut_core.Lut(data=data, axes=axes, model=model, meta={"source": str(path)})


def _new_node(tree, node_type, name, location, label=None):
    node = tree.nodes.new(node_type)
    node.name = name
    node.label = label or name.removeprefix("Skin ")
    node.location = location
    return node


class _Tree:
    """Small helpers for building the material's node tree (sockets by name)."""

    def __init__(self, tree):
        self.tree = tree
        self.link = tree.links.new

    def node(self, node_type, name, location, label=None, **props):
        node = _new_node(self.tree, node_type, name, location, label)
        for key, value in props.items():
            setattr(node, key, value)
        return node

    def vmath(self, operation, a, b, name, location):
        node = self.node("ShaderNodeVectorMath", name, location, operation=operation)
        for socket, value in zip(node.inputs, (a, b)):
            if value is None:
                continue
            if isinstance(value, (tuple, list)):
                socket.default_value = value
            else:
                self.link(value, socket)
        return node.outputs["Value" if operation == "DOT_PRODUCT" else "Vector"]

    def math(self, operation, a, b, name, location, clamp=False):
        node = self.node("ShaderNodeMath", name, location, operation=operation, use_clamp=clamp)
        for socket, value in zip(node.inputs, (a, b)):
            if isinstance(value, (int, float)):
                socket.default_value = value
            else:
                self.link(value, socket)
        return node.outputs["Value"]

    def total(self, sockets, name, location):
        """Sum of vector sockets (a zero vector when empty)."""
        if not sockets:
            node = self.node("ShaderNodeCombineXYZ", name, location)
            return node.outputs["Vector"]
        result = sockets[0]
        for index, socket in enumerate(sockets[1:]):
            result = self.vmath("ADD", result, socket, f"{name} {index + 1}", (location[0] + 160 * index, location[1]))
        return result

    def lit_by_eevee(self, normal, name, location):
        """EEVEE's diffuse lighting of a white surface with ``normal``: all lights, shadows and the world."""
        diffuse = self.node("ShaderNodeBsdfDiffuse", name, location)
        diffuse.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        self.link(normal, diffuse.inputs["Normal"])
        to_rgb = self.node("ShaderNodeShaderToRGB", f"{name} RGB", (location[0] + 180, location[1]))
        self.link(diffuse.outputs["BSDF"], to_rgb.inputs["Shader"])
        return to_rgb.outputs["Color"]


def _surface_inputs(t, obj, textures, plan, baked, curvature_per_mm):
    """Albedo, normals, curvature and specular alpha sockets shared by every light."""
    albedo_image, normal_image, specular_image, albedo_color = textures
    link = t.link
    uv_name = obj.data.uv_layers.active.name if obj.data.uv_layers.active else obj.data.uv_layers[0].name
    uv = t.node("ShaderNodeUVMap", "Skin UV", (-1500, 0), uv_map=uv_name)
    geometry = t.node("ShaderNodeNewGeometry", "Skin Geometry", (-1500, -400))
    out = {"geometry": geometry, "position": geometry.outputs["Position"], "smooth": geometry.outputs["Normal"],
           "view": geometry.outputs["Incoming"]}
    if albedo_image is not None:
        albedo = t.node("ShaderNodeTexImage", "Skin Albedo", (-1200, 300), image=albedo_image)
        link(uv.outputs["UV"], albedo.inputs["Vector"])
        out["albedo"] = albedo.outputs["Color"]
    else:
        albedo = t.node("ShaderNodeRGB", "Skin Albedo", (-1200, 300))
        albedo.outputs[0].default_value = albedo_color or DEFAULT_ALBEDO
        out["albedo"] = albedo.outputs[0]
    out["normal"] = geometry.outputs["Normal"]
    normal_uv = uv_name
    if normal_image is not None and plan["channel_normals"]:
        texture = t.node("ShaderNodeTexImage", "Skin Normal Texture", (-1200, 0), image=normal_image)
        normal_image.colorspace_settings.is_data = True
        link(uv.outputs["UV"], texture.inputs["Vector"])
        normal_map = t.node("ShaderNodeNormalMap", "Skin Normal Map", (-900, 0), space="TANGENT", uv_map=uv_name)
        link(texture.outputs["Color"], normal_map.inputs["Color"])
        out["normal"] = normal_map.outputs["Normal"]
    out["channel"] = None
    normal_images = [bpy.data.images[n] for n in (baked or {}).get("normal_images") or []]
    if plan["channel_normals"] and normal_images:
        out["channel"] = []
        for index, (channel, image) in enumerate(zip(("Red", "Green", "Blue"), normal_images)):
            y = -800 - 250 * index
            texture = t.node("ShaderNodeTexImage", f"{SOFTENED_PREFIX}{channel} Texture", (-1200, y), image=image)
            texture_uv = t.node("ShaderNodeUVMap", f"{SOFTENED_PREFIX}{channel} UV", (-1500, y), uv_map=normal_uv)
            link(texture_uv.outputs["UV"], texture.inputs["Vector"])
            softened = t.node("ShaderNodeNormalMap", f"{SOFTENED_PREFIX}{channel}", (-900, y), space="TANGENT",
                              uv_map=normal_uv)
            link(texture.outputs["Color"], softened.inputs["Color"])
            out["channel"].append(softened.outputs["Normal"])
    # The Lambert normal EEVEE lights: the green channel's (moderately softened) normal.
    if out["channel"]:
        out["lambert"] = out["channel"][1]
    elif plan["channel_normals"]:
        mix = t.node("ShaderNodeMix", "Skin Lambert Normal Blend", (-600, -300), data_type="VECTOR")
        nodes.socket(mix.inputs, "Factor_Float").default_value = GREEN_SOFTENING
        link(out["normal"], nodes.socket(mix.inputs, "A_Vector"))
        link(out["smooth"], nodes.socket(mix.inputs, "B_Vector"))
        out["lambert"] = t.vmath("NORMALIZE", nodes.socket(mix.outputs, "Result_Vector"), None, "Skin Lambert Normal",
                                 (-400, -300))
    else:
        out["lambert"] = out["smooth"]
    record = baked or {}
    if plan["curvature_texture"] and record.get("curvature_image"):
        bake_uv = t.node("ShaderNodeUVMap", "Skin Curvature UV", (-1500, -1600), uv_map=record["uv_map"])
        texture = t.node("ShaderNodeTexImage", "Skin Curvature", (-1200, -1600),
                         image=bpy.data.images[record["curvature_image"]])
        link(bake_uv.outputs["UV"], texture.inputs["Vector"])
        # The texture holds the LUT's axis s = curvature * r_min: back to 1/mm for the group.
        out["curvature"] = t.math("DIVIDE", texture.outputs["Color"], float(record.get("min_radius_mm", 1.0)),
                                  "Skin Curvature per mm", (-900, -1600))
    elif plan["curvature_texture"] and CURVATURE_ATTRIBUTE in obj.data.attributes:
        attribute = t.node("ShaderNodeAttribute", "Skin Curvature", (-900, -1600), attribute_type="GEOMETRY",
                           attribute_name=CURVATURE_ATTRIBUTE)
        out["curvature"] = attribute.outputs["Fac"]
    else:
        value = t.node("ShaderNodeValue", "Skin Curvature", (-900, -1600), label="Curvature (1/mm)")
        value.outputs[0].default_value = plan.curvature_per_mm if record else curvature_per_mm
        out["curvature"] = value.outputs[0]
    out["specular_alpha"] = None
    if plan["specular_map"] and specular_image is not None:
        texture = t.node("ShaderNodeTexImage", "Skin Specular Map", (-1200, -1850), image=specular_image)
        link(uv.outputs["UV"], texture.inputs["Vector"])
        out["specular_alpha"] = texture.outputs["Alpha"]
    return out


def _shading_group_inputs(t, node, surface, light_dir, mode):
    link = t.link
    link(surface["normal"], node.inputs["Normal"])
    link(light_dir, node.inputs["Light Direction"])
    link(surface["view"], node.inputs["View Direction"])
    if "Curvature" in node.inputs:
        link(surface["curvature"], node.inputs["Curvature"])
    if "Smooth Normal" in node.inputs:
        link(surface["smooth"], node.inputs["Smooth Normal"])
    if mode == "baked":
        for channel, socket in zip(("Red", "Green", "Blue"), surface["channel"]):
            link(socket, node.inputs[f"{channel} Normal"])
    if surface["specular_alpha"] is not None and "Specular Alpha" in node.inputs:
        link(surface["specular_alpha"], node.inputs["Specular Alpha"])


def _build_material_tree(material, obj, plan, scene_lights, groups, textures, baked, curvature_per_mm):
    """The plan's material: per light, its Skin Light, shading and mix groups, on EEVEE's own lighting."""
    tree = material.node_tree
    lights.remove_drivers(tree)
    tree.nodes.clear()
    t = _Tree(tree)
    surface = _surface_inputs(t, obj, textures, plan, baked, curvature_per_mm)
    shadows = plan["shadows"]
    eevee_lambert = shadows or plan["world_light"]
    mode = groups["mode"]
    light_nodes = []
    for index, light_object in enumerate(scene_lights):
        y = 600 - 700 * index
        name = light_object.name
        light_node = t.node("ShaderNodeGroup", f"Skin Light {name}", (-300, y), label=f"Light: {name}")
        light_node.node_tree = groups["light"][light_object.data.type]
        t.link(surface["position"], light_node.inputs["Position"])
        lights.drive_light_group(light_node, light_object)
        shading = t.node("ShaderNodeGroup", f"Skin Shading {name}", (0, y), label=groups["shading"].name)
        shading.node_tree = groups["shading"]
        shading.width = 220
        _shading_group_inputs(t, shading, surface, light_node.outputs["Direction"], mode)
        light_nodes.append((light_object, light_node, shading))

    lambert = t.lit_by_eevee(surface["lambert"], "Skin EEVEE Diffuse", (300, 900)) if eevee_lambert else None
    visibility = None
    if shadows and light_nodes:
        visibility = _visibility(t, lambert, light_nodes, surface["lambert"], (0, 1300))
    scatter, specular = [], []
    for index, (light_object, light_node, shading) in enumerate(light_nodes):
        y = 600 - 700 * index
        name = light_object.name
        mix = t.node("ShaderNodeGroup", f"Skin Mix {name}", (300, y), label=f"Mix: {name}")
        # Forced on, every light gets a visibility probe, even one that casts no shadow (V is then 1).
        shadowed = shadows and (lights.casts_shadow(light_object) or plan.effects["shadows"].forced)
        mix.node_tree = groups["mix_shadowed"] if shadowed else groups["mix"]
        diffuse_out = "Diffuse" if plan["pre_integrated"] else "Diffuse Color"
        specular_out = "Specular" if plan["pre_integrated"] else "Specular Color"
        t.link(shading.outputs[diffuse_out], mix.inputs["Diffuse"])
        t.link(shading.outputs[specular_out], mix.inputs["Specular"])
        t.link(light_node.outputs["Radiance"], mix.inputs["Radiance"])
        t.link(light_node.outputs["Direction"], mix.inputs["Light Direction"])
        if "Lambert Normal" in mix.inputs:
            t.link(surface["lambert"], mix.inputs["Lambert Normal"])
        if shadowed:
            t.link(surface["smooth"], mix.inputs["Geometry Normal"])
            t.link(visibility, mix.inputs["Visibility"])
        scatter.append(mix.outputs["Scatter"])
        specular.append(mix.outputs["Specular"])

    diffuse_light = t.total(scatter, "Skin Scatter Sum", (600, 200))
    if eevee_lambert:
        diffuse_light = t.vmath("ADD", lambert, diffuse_light, "Skin Diffuse Light", (900, 400))
    reflected = t.vmath("MULTIPLY", diffuse_light, surface["albedo"], "Skin Albedo x Light", (1100, 300))
    final = t.vmath("ADD", reflected, t.total(specular, "Skin Specular Sum", (600, -200)), "Skin Final", (1300, 200))
    final = t.vmath("MAXIMUM", final, (0.0, 0.0, 0.0), "Skin Final >= 0", (1500, 200))
    emission = t.node("ShaderNodeEmission", "Skin Emission", (1700, 200))
    t.link(final, emission.inputs["Color"])
    output = t.node("ShaderNodeOutputMaterial", "Skin Output", (1900, 200))
    t.link(emission.outputs["Emission"], output.inputs["Surface"])


def _visibility(t, lambert, light_nodes, lambert_normal, location):
    """EEVEE's shadowing at the point: the Lambert lighting EEVEE computed (all lights, shadows), divided by
    what the lights would give unshadowed (sum of R_j saturate(N_s.L_j)); clamped to [0, 1].

    One estimate serves every light (a point in one light's shadow and not another's gets their blend),
    and world light makes it read high.  Where N_s.L is small the ratio is ill-conditioned; the mix group
    ignores shadows there anyway (see node_groups/skin_light_mix.py), so nothing blows up: Blender's
    Math Divide returns 0 for 0/0 and the result is clamped."""
    x, y = location
    third = (1.0 / 3.0,) * 3
    measured = t.vmath("DOT_PRODUCT", lambert, third, "Skin Lambert Mean", (x, y))
    expected = None
    for j, (light_object, light_node, _) in enumerate(light_nodes):
        name = light_object.name
        mean = t.vmath("DOT_PRODUCT", light_node.outputs["Radiance"], third, f"Skin Radiance Mean {name}",
                       (x, y - 150 - 120 * j))
        cosine = t.vmath("DOT_PRODUCT", lambert_normal, light_node.outputs["Direction"], f"Skin N_s.L {name}",
                         (x, y - 210 - 120 * j))
        cosine = t.math("MAXIMUM", cosine, 0.0, f"Skin N_s.L+ {name}", (x + 180, y - 210 - 120 * j))
        term = t.math("MULTIPLY", mean, cosine, f"Skin Unshadowed {name}", (x + 360, y - 180 - 120 * j))
        expected = term if expected is None else t.math("ADD", expected, term, f"Skin Unshadowed Sum {j}",
                                                        (x + 540, y - 180 - 120 * j))
    return t.math("DIVIDE", measured, expected, "Skin Visibility", (x + 720, y), clamp=True)


def find_albedo_color(material):
    """The constant base colour of ``material``'s Principled BSDF (or the skin material's), else None."""
    if material is None or material.node_tree is None:
        return None
    if material.get(MODEL_KEY):
        node = material.node_tree.nodes.get("Skin Albedo")
        return tuple(node.outputs[0].default_value) if node is not None and node.type == "RGB" else None
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED" and not node.inputs["Base Color"].is_linked:
            return tuple(node.inputs["Base Color"].default_value)
    return None


def find_specular_map(material):
    """An image feeding the Principled BSDF's specular level (its alpha is the paper's specular map)."""
    if material is None or material.node_tree is None:
        return None
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED":
            for name in ("Specular IOR Level", "Specular"):
                if name in node.inputs:
                    found = _linked_image(node.inputs[name], depth=2)
                    if found is not None:
                        return found
    if material.get(MODEL_KEY):
        node = material.node_tree.nodes.get("Skin Specular Map")
        return node.image if node is not None else None
    return None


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


def describe_scene(obj, scene, scene_lights, textures, baked, curvature_per_mm, lod_pixels):
    from ..core.effects import LightDescription, SceneDescription

    albedo_image, normal_image, specular_image = textures[:3]
    shadows_enabled = bool(getattr(scene.eevee, "use_shadows", True))
    record = baked or {}
    return SceneDescription(
        lights=tuple(LightDescription(ob.name, ob.data.type, lights.casts_shadow(ob)) for ob in scene_lights),
        shadows_enabled=shadows_enabled,
        has_normal_map=normal_image is not None,
        has_baked_normals=bool(record.get("normal_images")),
        has_specular_map=specular_image is not None,
        has_curvature_map=bool(record.get("curvature_image")) or CURVATURE_ATTRIBUTE in obj.data.attributes,
        curvature_stats=record.get("curvature_stats"),
        constant_curvature_per_mm=curvature_per_mm,
        world_light=world_lights_the_scene(scene),
        projected_pixels=projected_pixels(obj, scene),
        lod_pixels=lod_pixels,
    )


def plan_for(obj, scene, model="PRE_INTEGRATED", light=None, curvature_per_mm=0.1, lod_pixels=None, overrides=None):
    """(plan, lights, textures, baked record) for ``obj`` in ``scene``: what apply_skin_material would build."""
    from ..core.effects import DEFAULT_LOD_PIXELS, plan_effects
    from .bake import baked_record

    overrides = dict(overrides or {})
    if model != "AUTO":
        overrides["pre_integrated"] = model == "PRE_INTEGRATED"
    current = obj.active_material
    albedo_image, normal_image = find_textures(current)
    textures = (albedo_image, normal_image, find_specular_map(current), find_albedo_color(current))
    baked = baked_record(obj)
    scene_lights = [light] if light is not None else lights.lights_reaching(scene, obj)
    description = describe_scene(obj, scene, scene_lights, textures, baked, curvature_per_mm,
                                 DEFAULT_LOD_PIXELS if lod_pixels is None else lod_pixels)
    try:
        plan = plan_effects(description, overrides)
    except ValueError as ex:
        raise SkinShadingError(str(ex)) from ex
    return plan, scene_lights, textures, baked


def apply_skin_material(
    obj,
    model: str = "PRE_INTEGRATED",
    *,
    scene=None,
    light=None,
    lut_path=None,
    lut_size: int = 256,
    lut_model: str = "ring",
    min_radius_mm: float = 1.0,
    curvature_per_mm: float = 0.1,
    overrides: dict | None = None,
    lod_pixels: float | None = None,
    keep_render_passes: bool = False,
) -> ApplyResult:
    """Give ``obj`` the skin material: 'PRE_INTEGRATED', 'WRAP', or 'AUTO' (the plan picks by screen size).

    Every visible light that reaches the object (light linking respected) drives the material, or only
    ``light`` when given; EEVEE's shadows and the world come in through a Diffuse BSDF (see
    node_groups/skin_light_mix.py).  The effects plan (``skin_shading.core.effects``) decides what is
    simulated; ``overrides`` ({effect: True/False}) forces effects.  ``keep_render_passes`` trades the
    faster render method for EEVEE's data passes (see ``set_render_method``).  Reuses the albedo, normal and
    specular textures of the object's current material and the maps of the last bake.  Raises
    ``SkinShadingError`` with a message for bad input, having changed nothing.
    """
    if model not in MODELS:
        raise SkinShadingError(f"unknown skin model {model!r}: use one of {', '.join(MODELS)}")
    _check_object(obj)
    if not (curvature_per_mm >= 0 and curvature_per_mm < float("inf")):
        raise SkinShadingError(f"curvature must be a finite value >= 0 (1/mm), got {curvature_per_mm}")
    scene = scene or bpy.context.scene
    if light is not None and light.type != "LIGHT":
        raise SkinShadingError(f"'{light.name}' is not a light")
    overrides = dict(overrides or {})
    current = obj.active_material
    plan, scene_lights, textures, baked = plan_for(obj, scene, model, light, curvature_per_mm, lod_pixels, overrides)
    albedo_image, normal_image = textures[:2]
    lut = load_lut(lut_path, lut_size, lut_model, min_radius_mm) if plan["pre_integrated"] else None
    notes = []
    if not scene_lights:
        notes.append("No light reaches the object: only the world lights it; add a light and apply again")

    created = []

    def ensure(kind, params, bound=None):
        graph = nodes.record(kind, params)
        had = bpy.data.node_groups.get(graph.name) is not None
        tree = nodes.ensure_group(graph, bound or {})
        if not had:
            created.append(tree)
        return tree

    try:
        lut_image = None
        if plan["pre_integrated"]:
            known = set(bpy.data.images)
            lut_image = images.image_from_lut(lut)
            if lut_image not in known:
                created.append(lut_image)
            if plan["channel_normals"] and baked and baked.get("normal_images"):
                mode = "baked"
            elif plan["channel_normals"]:
                mode = "blend"  # the detailed normal is the geometry's when there is no normal map
            else:
                mode = "single"
            axes = lut.axes
            default_lut = (lut.model, axes.width, axes.height, axes.min_radius_mm) == ("ring", 256, 256, 1.0)
            tag = None if default_lut else f"{lut.model} {axes.width}x{axes.height} r{axes.min_radius_mm:g}"
            if "source" in lut.meta:  # a LUT from a file: its own group
                tag = Path(lut.meta["source"]).stem
            shading = ensure("PRE_INTEGRATED", {"lut_width": axes.width, "lut_height": axes.height,
                                                "min_radius_mm": axes.min_radius_mm, "normals": mode,
                                                "lut_tag": tag},
                             {"lut": lut_image})
        else:
            mode = "wrap"
            shading = ensure("WRAP", {})
        eevee_lambert = plan["shadows"] or plan["world_light"]
        groups = {
            "mode": mode,
            "shading": shading,
            "light": {t: ensure("LIGHT", {"light_type": t}) for t in sorted({ob.data.type for ob in scene_lights})},
        }
        shadowed = [ob for ob in scene_lights if plan["shadows"]
                    and (lights.casts_shadow(ob) or plan.effects["shadows"].forced)]
        if len(shadowed) < len(scene_lights):  # only build the groups some light uses
            groups["mix"] = ensure("LIGHT_MIX", {"shadows": False, "eevee_lambert": eevee_lambert})
        if shadowed:
            mix_params = {"shadows": True, "eevee_lambert": True}
            bound = {}
            if plan["shadow_scatter"]:
                from ..core.lut import ShadowLutAxes

                shadow_axes = ShadowLutAxes()
                known = set(bpy.data.images)
                shadow_image = images.shadow_lut_image(shadow_axes)
                if shadow_image not in known:
                    created.append(shadow_image)
                bound["shadow_lut"] = shadow_image
                mix_params.update(shadow_scatter=True, shadow_lut_width=shadow_axes.width,
                                  shadow_lut_height=shadow_axes.height, shadow_min_mm=shadow_axes.min_width_mm,
                                  shadow_max_mm=shadow_axes.max_width_mm)
            groups["mix_shadowed"] = ensure("LIGHT_MIX", mix_params, bound)
        if current is not None and current.get(MODEL_KEY):
            material = current
        else:
            material = bpy.data.materials.new(f"{obj.name} Skin")
            created.append(material)
            if bpy.app.version < (5, 0, 0):  # node trees are always on from 5.0 (use_nodes is deprecated)
                material.use_nodes = True
            material[ORIGINAL_KEY] = current.name if current is not None else ""
        _build_material_tree(material, obj, plan, scene_lights, groups, textures, baked, curvature_per_mm)
        set_render_method(material, eevee_lambert, keep_render_passes)
        material[MODEL_KEY] = "PRE_INTEGRATED" if plan["pre_integrated"] else "WRAP"
        material[REQUEST_KEY] = model
        material[PLAN_KEY] = json.dumps(plan.lines())
        material[OVERRIDES_KEY] = json.dumps({k: v for k, v in overrides.items() if k != "pre_integrated"})
        material[SIGNATURE_KEY] = scene_signature(plan, scene_lights)
        material[OPTIONS_KEY] = json.dumps({
            "model": model, "lut_size": lut_size, "lut_model": lut_model, "min_radius_mm": min_radius_mm,
            "curvature_per_mm": curvature_per_mm, "lod_pixels": lod_pixels, "overrides": overrides,
            "light": light.name if light is not None else None, "keep_render_passes": keep_render_passes})
    except Exception:
        for datablock in reversed(created):
            collection = {bpy.types.Image: bpy.data.images, bpy.types.Material: bpy.data.materials}.get(
                type(datablock), bpy.data.node_groups)
            collection.remove(datablock)
        raise
    if material is not current:
        if len(obj.material_slots) == 0:
            obj.data.materials.append(material)
        else:
            obj.material_slots[obj.active_material_index].material = material
    # Evaluate the new drivers now: Blender 4.2's render depsgraph otherwise starts from the stored
    # defaults until the next scene update.
    bpy.context.view_layer.update()
    return ApplyResult(material, shading, lut_image, scene_lights[0] if scene_lights else None, notes,
                       plan=plan, lights=list(scene_lights))


def set_render_method(material, reads_eevee_lighting: bool, keep_render_passes: bool = False) -> None:
    """EEVEE's render method for the skin material.

    A material that reads EEVEE's lighting (Shader to RGB) is shaded in EEVEE's forward pipeline
    whatever its method.  Rendered Dithered it cost 1.47x a Principled BSDF's frame on llvmpipe;
    Blended with Transparency Overlap off (a depth pre-pass, then only the front-most surface is
    shaded, as for an opaque surface) 1.03-1.20x, with the same pixels (``python -m
    skin_shading bench render``, tests/test_scene_skin.py).  Blended surfaces write no data passes
    (such as Normal), so ``keep_render_passes`` keeps Dithered.  A fully analytic material (no
    Shader to RGB) stays in the deferred pipeline: Dithered.
    """
    blended = reads_eevee_lighting and not keep_render_passes
    material.surface_render_method = "BLENDED" if blended else "DITHERED"
    material.use_transparency_overlap = not blended


def scene_signature(plan, scene_lights) -> str:
    """Changes whenever the material's nodes would: the plan and the lights (name, type, shadow)."""
    light_part = ";".join(f"{ob.name}:{ob.data.type}:{int(lights.casts_shadow(ob))}" for ob in scene_lights)
    return f"{plan.signature()}|{light_part}"
