"""glTF export of the skin material: a standard PBR material, with the skin's own maps beside it.

Blender's glTF exporter (``io_scene_gltf2``) asks every enabled add-on for a
``glTF2ExportUserExtension`` class (``skin_shading/__init__.py`` exposes ``SkinGltfExtension`` under
that name, imported on first use).  So with the extension enabled, File > Export > glTF 2.0 and
``bpy.ops.export_scene.gltf`` write every skin material as described here; ``export_gltf`` is the
same export as one call for scripts and pipelines.

What the exporter writes by itself, and what this hook changes
---------------------------------------------------------------
The exporter reads the Principled BSDF behind the material's *active* Material Output.  The skin
material's active output is "Skin Output Cycles" (a Principled BSDF, Random Walk (Skin), fed by the
user's albedo and normal map and by the group's Roughness and Specular IOR Level): the exporter gets
the base colour texture and the normal texture right, but it cannot follow the group's outputs back
to the group node's unlinked input values, so it leaves ``roughnessFactor`` out (glTF's default 1.0,
where the skin has 0.45) and writes no specular or IOR.  When the user has clicked "Skin Output
EEVEE" (which makes it the active output), the exporter follows the EEVEE shader into the group and
writes a black base colour, a softened normal map as the emissive texture and emissive factor 1.

That is the exporter of 4.2 and 5.0.  The exporter of 5.2 (io_scene_gltf2 5.2) first flattens the
material with ``bpy.types.InlineShaderNodes.from_material``, which keeps only the Material Output
targeted at *All* (as Blender picks one output per render target; the exporter's is All).  The
skin's outputs target Cycles and EEVEE, so the flattened tree has no output at all, only the AOVs:
on its own the 5.2 exporter finds no Principled BSDF and writes no base colour texture and no normal
texture.

For every skin material (``material["skin_shading_model"]``) the hook:

* makes "Skin Output Cycles" the active output, targeted at *All*, for the length of the export
  (the first hook the exporter calls switches it, the last switches the active output and the
  target back; an export that raises half-way leaves the Cycles output active and targeted at All,
  which changes no render: Cycles takes the All output when none targets Cycles, and EEVEE prefers
  the output targeted at EEVEE whichever is active);
* fixes the PBR part: ``baseColorTexture`` the albedo (from the exporter) or ``baseColorFactor``
  the group's constant Albedo, ``normalTexture`` the user's normal map (from the exporter),
  ``metallicFactor`` 0, ``roughnessFactor`` the group's Specular Roughness (when unlinked),
  ``KHR_materials_specular`` (``specularFactor`` = Specular Intensity, above 1 carried by
  ``specularColorFactor`` as the exporter does for Blender's IOR Level) and ``KHR_materials_ior``
  (the Cycles BSDF's IOR, 1.4: skin's F0 of 0.028); no emissive texture, factor or strength;
* replaces the material's internal custom properties (``skin_shading_plan``, ``_options``,
  ``_signature`` ...: Blender-side JSON strings, exported as extras when "Custom Properties" is on)
  by one documented ``extras["skin_shading"]`` object, below; the user's own custom properties stay;
* writes the skin's maps as sidecar files beside the .glb / .gltf and names them in the extras.

``extras["skin_shading"]`` (schema version 2)
---------------------------------------------
Written for every skin material, whatever the exporter's "Custom Properties" option says (the maps
are what this extension exports).  Keys whose map the material lacks are left out.  Version 2 is
version 1 with the ``thickness`` section added: every key of version 1 is kept as it was, so a
reader of version 1 reads a version 2 block unchanged::

    {
      "version": 2,
      "model": "PRE_INTEGRATED" | "WRAP",          # material["skin_shading_model"]
      "specular_model": "PHYSICAL" | "PAPER",
      "scatter_scale": 1.0,                         # the group's Scatter Scale (profile width factor k)
      "profile": {"preset": "DEON", "name": ..., "variances_mm2": [...], "weights_rgb": [[r, g, b], ...],
                  "mean_distance_mm": [r, g, b]},   # the sum-of-Gaussians diffusion profile
      "controls": {"Specular Roughness": 0.45, ...},   # every unlinked value of the group's inputs
      "files": {"format": "png16" | "exr", "colorspace": ..., "row_order": ...},
      "curvature": {
        "uri": "<stem>_<material>_curvature.png",   # single channel
        "encoding": "s = clamp(curvature_per_mm * r_min, 0, 1)",
        "decode": "curvature_per_mm = s / r_min",
        "min_radius_mm": 1.0,                       # r_min
        "texCoord": 0, "uv_map": "UVMap",           # TEXCOORD_<n> of the mesh (the exporter writes every
                                                    # UV map, in order)
        "material_uses": "texture" | "constant" | "attribute",
        "constant_per_mm": 0.05                     # what the material uses when not the texture
      },
      "softened_normals": {
        "red": uri, "green": uri, "blue": uri,      # the normal map softened per colour channel (RGB)
        "space": "tangent", "convention": "OPENGL", # +Y up, as glTF's normalTexture
        "encoding": "rgb = n * 0.5 + 0.5", "texCoord": 0, "uv_map": "UVMap"
      },
      "lut": {
        "uri": "<stem>_<material>_lut.png",         # RGB: D(N.L, curvature) per colour channel
        "model": "ring", "axes": {...},             # skin_shading.core.lut.LutAxes.to_dict(), as the
                                                    # `lut` command's JSON sidecar
        "lookup": "...",                            # with the Scatter Scale
        "row_order": "..."
      },
      "shadow_lut": {"uri": ..., "axes": {...}},    # Penner's penumbra LUT, when shadows scatter
      "thickness": {                                # version 2: the bake's thickness map, when it has one
        "uri": "<stem>_<material>_thickness.exr",   # single channel (R)
        "encoding": "mm" | "exp(-d/4mm)",           # the bake record's thickness_encoding ("mm" without one)
        "code_mm": null | 4.0,                      # d0 of the code c = exp(-d / d0)
        "no_hit_mm": 100.0,                         # what a ray that left the mesh reads
        "decode": "...",                            # d (mm) from the texel, per encoding
        "format": "exr" | "png16",                  # "mm" is float EXR whatever maps_format says
        "texCoord": 0, "uv_map": "UVMap", "channels": "R",
        "material_uses": "texture" | "none"         # whether the material's transmission reads it now
      },
      "transmission": {                             # version 2, with "thickness": the model of T(d)
        "model": "...", "code_mm": 4.0, "albedo_range": [0.5, 0.9], "wrap": 0.3,
        "polynomials": {"inverse_length": [...], "c1": [...], "c2": [...]}   # transmission_extras()
      }
    }

Encoding "mm": the texel is the thickness d in mm through the mesh along the inward normal (100 =
no hit or 100 mm and more), written as float EXR.  Encoding "exp(-d/4mm)": the texel is
c = exp(-d / code_mm) in [0, 1] (0 = no hit), written like the other [0, 1] maps; d = -code_mm ln c.

Standard fields for engines (version 2)
---------------------------------------
A skin material whose bake has a thickness map also gets two Khronos extensions (in
``extensionsUsed``, never ``extensionsRequired``: an engine without them still shows the PBR part):

* ``KHR_materials_volume``: ``thicknessTexture`` (a texture embedded in the glTF, 8-bit greyscale PNG,
  so its G channel reads the value) holds min(d, VOLUME_MAX_MM) / VOLUME_MAX_MM, and ``thicknessFactor``
  is VOLUME_MAX_MM converted to the mesh's local units: mm / (mm per unit x the object's world scale);
  G x thicknessFactor is the baked thickness in the mesh's coordinates, as the extension defines it.
  No hit (and anything thicker) is clamped to VOLUME_MAX_MM.  ``attenuationColor`` and
  ``attenuationDistance`` (world units, as the extension defines it) make the volume's Beer-Lambert
  transmittance exp(-d / l_c) per channel, with l_c the diffusion length of the material's transmittance
  model per channel (``core.transmission.tail_geometry`` at the material's constant albedo, else
  ``DEFAULT_ALBEDO``, times the Scatter Scale: the exponential tail T(d) falls with):
  attenuationDistance = max(l_c), attenuationColor_c = exp(-max(l) / l_c).  It leaves out the model's
  amplitude C1 (T(d) ~ C1 exp(-d / l) past a few mm), so it is an approximation (docs/gltf.md).
* ``KHR_materials_diffuse_transmission``: ``diffuseTransmissionFactor`` DIFFUSE_TRANSMISSION_FACTOR
  and ``diffuseTransmissionColorTexture`` the albedo (the base colour texture; else the colour factor
  is the constant albedo).  Approximate: the material adds the light through thin parts to the
  diffuse light (T(d) x the back's irradiance x albedo), while the extension moves that share of the
  diffuse light from reflection to transmission (docs/gltf.md).

Tangents and camera (version 2)
-------------------------------
The softened normals and the normal map are tangent-space maps in Blender's MikkTSpace frame, the
one EEVEE shades with: ``export_gltf`` exports the mesh's ``TANGENT`` attribute (``export_tangents``)
and the scene's cameras (``export_cameras``) by default; from File > Export tick Data > Mesh >
Tangents and Include > Cameras (the export's log warns when a skin material goes out without tangents).

The pixel files are 16-bit PNG (value = code / 65535) by default, or float32 EXR
(``export_gltf(..., maps_format="exr")``), linear Non-Color data (no sRGB transfer), the top row
first as any image file: sampled with the glTF texture coordinates exactly as the material's own
textures.  The LUTs are tables, not textures: their row 0 (s = 0, flat) is the file's *bottom* row.

Sidecar files and overwriting
-----------------------------
Each map is ``<gltf stem>_<material>_<map>.<png|exr>`` beside the exported file (material names
reduced to letters, digits, ``-`` and ``_``), written atomically (a temporary file moved into place;
``skin_shading.core.imagefile``) after the whole glTF has been gathered.  Each file carries a mark
(the ``skin_shading:gltf_sidecar`` attribute: the glTF file name, the material, the map).
Re-exporting the same .glb replaces the sidecars that export wrote (the mark names the same glTF
file), as the exporter replaces the .glb.  A file of that name the mark does not claim (the user's,
or another export's) is never replaced: the map goes to the next free name (``..._curvature-1.png``),
the extras name that file, and the export's log says so.  ``export_gltf(..., overwrite_maps=True)``
replaces whatever has the name.  If a sidecar cannot be written, the files this export created are
removed, the material keeps no ``skin_shading`` extras (so the glTF never names a missing file), the
exporter's log gets an error and ``export_gltf`` raises ``SkinShadingError``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import bpy

from ..core import lut as lut_core
from ..core import thickness as thickness_core
from ..core import transmission as transmission_core
from ..errors import SkinShadingError
from . import images, surface
from . import options as options_module
from . import transmission as transmission_module

#: The key of the material's extras.
EXTRAS_KEY = "skin_shading"
SCHEMA_VERSION = 2
#: What the thickness map reads where its ray left the mesh, mm.
NO_HIT_MM = thickness_core.NO_HIT_MM
#: KHR_materials_volume's thickness is clamped here (mm): beyond it the material's red transmittance is
#: below 1/255 at the most transmissive albedo (``core.transmission.visible_thickness_mm``: 28.2 mm at
#: albedo 0.9, Scatter Scale 1), so a thicker part looks the same; an 8-bit texel steps by 0.125 mm.
VOLUME_MAX_MM = 32.0
#: KHR_materials_diffuse_transmission's factor: the share of the diffuse light sent through (docs/gltf.md).
DIFFUSE_TRANSMISSION_FACTOR = 0.25
#: File attribute marking a sidecar this module wrote (JSON: gltf, material, map).
SIDECAR_MARK = "skin_shading:gltf_sidecar"
MAPS_FORMATS = {"png": (".png", "png16"), "exr": (".exr", "exr")}
#: The material's internal custom properties (dropped from the exported extras).
INTERNAL_PREFIX = "skin_shading_"
CYCLES_OUTPUT = "Skin Output Cycles"
CYCLES_BSDF = "Skin Cycles"
#: The Material Output target the 5.2 exporter reads (its InlineShaderNodes keeps only that output).
EXPORT_TARGET = "ALL"
SKIN_IOR = 1.4
CURVATURE_ENCODING = "s = clamp(curvature_per_mm * r_min, 0, 1)"
COLORSPACE = "Non-Color data: linear values, no sRGB transfer"
FILE_ROWS = ("image files store the top row first; the maps are sampled with the glTF texture coordinates "
             "like the material's textures")
THICKNESS_DECODE = {"mm": "d_mm = texel (no_hit_mm where the ray left the mesh)",
                    "code": "d_mm = -code_mm * ln(texel); texel 0 = no hit (no_hit_mm)"}
LUT_ROWS = ("row 0 of the table (v = 0; for the LUT s = 0, flat) is the file's bottom row: with a top-left "
            "texture origin sample at (u, 1 - v)")


@dataclass
class ExportRequest:
    """What ``export_gltf`` asks of the hook (File > Export uses the defaults)."""

    maps_format: str = "png"
    overwrite_maps: bool = False
    write_maps: bool = True


@dataclass
class ExportReport:
    """What the hook did in one export (``export_gltf`` returns it; ``LAST_REPORT`` keeps the last)."""

    filepath: str = ""
    materials: list = field(default_factory=list)  # skin materials written
    files: list = field(default_factory=list)  # sidecar paths written
    kept: list = field(default_factory=list)  # existing files left alone (another name was used)
    warnings: list = field(default_factory=list)
    errors: list = field(default_factory=list)


_REQUESTS = [ExportRequest()]
LAST_REPORT = [None]


# -- reading the skin material -------------------------------------------------------------------

def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "material"


def _tree_images(tree, seen=None):
    """Images of the Image Texture nodes in ``tree`` and its groups."""
    seen = set() if seen is None else seen
    if tree is None or tree.as_pointer() in seen:
        return []
    seen.add(tree.as_pointer())
    found = []
    for node in tree.nodes:
        if node.type == "TEX_IMAGE" and node.image is not None:
            found.append(node.image)
        elif node.type == "GROUP":
            found += _tree_images(node.node_tree, seen)
    return found


def _pixels(image, channels):
    """(H, W, channels) float32, row 0 at the bottom, or None when the image has no pixels."""
    width, height = image.size
    if width == 0 or height == 0:
        return None
    data = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(data)
    return data.reshape(height, width, 4)[..., :channels].copy()


def _users(material):
    return [ob for ob in bpy.data.objects
            if ob.type == "MESH" and any(slot.material == material for slot in ob.material_slots)]


def _uv_index(material, uv_name):
    for ob in _users(material):
        index = ob.data.uv_layers.find(uv_name) if uv_name else -1
        if index >= 0:
            return index
    return 0 if not uv_name else None


def _number(value) -> float:
    """A float32 socket value as the shortest decimal that reads back as the same float32 (0.45, not
    0.44999998807907104)."""
    return float(str(np.float32(value)))


def _value(socket):
    value = socket.default_value
    try:
        return [_number(v) for v in value]
    except TypeError:
        return _number(value)


def _linked_node(socket):
    return socket.links[0].from_node if socket is not None and socket.is_linked else None


def _key_radius(key: str):
    """The LUT's r_min from its image's tag (``ring:256x256:r1:<digest>``, ``file:<name>:<digest>:r1``)."""
    found = re.findall(r":r([0-9.eE+-]+)(?=:|$)", key)
    try:
        return float(found[-1]) if found else None
    except ValueError:
        return None


@dataclass
class SkinMaterialInfo:
    """What a skin material exports: the PBR values and the maps (images, not yet files)."""

    roughness: float | None
    specular_intensity: float | None
    ior: float
    albedo: list | None  # RGBA when the albedo is a constant
    extras: dict
    maps: list  # (map, image, channels, section of the extras, key in the section)
    diffusion_lengths_mm: tuple = (1.0, 1.0, 1.0)  # the transmittance's decay length per channel (volume)


def describe(material) -> SkinMaterialInfo | None:
    """The glTF description of a skin material (None for any other material)."""
    if not surface.is_skin(material):
        return None
    group = surface.group_node(material)
    tree = material.node_tree
    options = options_module.read(material) or options_module.SkinOptions()
    inputs = group.inputs if group is not None else {}

    def unlinked(name):
        socket = inputs.get(name) if group is not None else None
        return _value(socket) if socket is not None and not socket.is_linked else None

    controls = {}
    for socket in (group.inputs if group is not None else ()):
        if not socket.is_linked and socket.type in ("VALUE", "RGBA", "INT"):
            controls[socket.name] = _value(socket)
    extras = {"version": SCHEMA_VERSION, "model": material.get(surface.MODEL_KEY),
              "specular_model": options.specular}
    if unlinked("Scatter Scale") is not None:
        extras["scatter_scale"] = unlinked("Scatter Scale")
    try:
        profile = options_module.profile_for(options)
    except SkinShadingError:
        profile = None
    if profile is not None:
        extras["profile"] = {"preset": options.profile, **profile.to_dict(),
                             "mean_distance_mm": [float(x) for x in profile.mean_distance_mm()]}
    extras["controls"] = controls

    cycles = tree.nodes.get(CYCLES_BSDF)
    ior_socket = cycles.inputs.get("IOR") if cycles is not None and cycles.type == "BSDF_PRINCIPLED" else None
    ior = SKIN_IOR
    if ior_socket is not None and not ior_socket.is_linked:
        ior = _number(ior_socket.default_value)
    albedo = unlinked("Albedo")

    maps = []
    _, record = _bake_record(material)
    # Curvature: what feeds the group's Curvature input, and the bake's map in any case.
    curvature_node = tree.nodes.get("Skin Curvature")
    curvature = {"encoding": CURVATURE_ENCODING, "decode": "curvature_per_mm = s / r_min"}
    curvature_image, uv_name = None, None
    source = _linked_node(inputs.get("Curvature")) if group is not None else None
    if curvature_node is not None and curvature_node.type == "TEX_IMAGE" and source is not None:
        curvature["material_uses"] = "texture"
        curvature_image = curvature_node.image
        uv_node = tree.nodes.get("Skin Curvature UV")
        uv_name = uv_node.uv_map if uv_node is not None and uv_node.type == "UVMAP" else None
    elif source is not None and source.type == "ATTRIBUTE":
        curvature.update(material_uses="attribute", attribute=source.attribute_name)
    elif source is not None and source.type == "VALUE":
        curvature.update(material_uses="constant", constant_per_mm=_number(source.outputs[0].default_value))
    elif unlinked("Curvature") is not None:
        curvature.update(material_uses="constant", constant_per_mm=unlinked("Curvature"))
    if record is not None:
        if curvature_image is None and record.get("curvature_image"):
            curvature_image = bpy.data.images.get(record["curvature_image"])
            uv_name = record.get("uv_map")
        curvature["min_radius_mm"] = float(record.get("min_radius_mm", 1.0))
    else:
        divide = tree.nodes.get("Skin Curvature per mm")
        curvature["min_radius_mm"] = (float(divide.inputs[1].default_value) if divide is not None
                                      and divide.type == "MATH" else float(options.min_radius_mm))
    if curvature_image is not None:
        curvature.update(uv_map=uv_name, texCoord=_uv_index(material, uv_name), channels="R")
        maps.append(("curvature", curvature_image, 1, "curvature", "uri"))
    extras["curvature"] = curvature

    thickness_image = transmission_module.thickness_image(record)
    if thickness_image is not None:
        encoding = _thickness_encoding(record, thickness_image)
        thickness = {"encoding": encoding, "code_mm": (thickness_core.THICKNESS_CODE_MM if encoding == thickness_core.THICKNESS_ENCODING else None), "no_hit_mm": NO_HIT_MM,
                     "decode": THICKNESS_DECODE.get("mm" if encoding == "mm" else "code",
                                                    "unknown encoding: see the bake that wrote it"),
                     "uv_map": record.get("uv_map"), "texCoord": _uv_index(material, record.get("uv_map")),
                     "channels": "R",
                     "material_uses": "texture" if transmission_module.current_state(material) else "none"}
        extras["thickness"] = thickness
        extras["transmission"] = transmission_extras()
        maps.append(("thickness", thickness_image, 1, "thickness", "uri"))

    softened = {}
    uv_name = None
    for channel in ("Red", "Green", "Blue"):
        node = tree.nodes.get(f"{surface.SOFTENED_PREFIX}{channel} Texture")
        if node is not None and node.type == "TEX_IMAGE" and node.image is not None:
            softened[channel.lower()] = node.image
            uv_node = tree.nodes.get(f"{surface.SOFTENED_PREFIX}{channel} UV")
            uv_name = uv_node.uv_map if uv_node is not None and uv_node.type == "UVMAP" else uv_name
    if len(softened) == 3:
        convention = (record or {}).get("normal_convention") or "OPENGL"
        entry = {"space": "tangent", "convention": convention, "encoding": "rgb = n * 0.5 + 0.5",
                 "uv_map": uv_name, "texCoord": _uv_index(material, uv_name)}
        for channel, image in softened.items():
            maps.append((f"normal_{channel}", image, 3, "softened_normals", channel))
        extras["softened_normals"] = entry

    for image in dict.fromkeys(_tree_images(group.node_tree if group is not None else None)):
        key = str(image.get(images.LUT_KEY, ""))
        if not key:
            continue
        if key.startswith("shadow:"):
            match = re.match(r"shadow:(\d+)x(\d+):([0-9.eE+-]+)-([0-9.eE+-]+)", key)
            axes = lut_core.ShadowLutAxes()
            if match:
                axes = lut_core.ShadowLutAxes(int(match.group(1)), int(match.group(2)),
                                              float(match.group(3)), float(match.group(4)))
            entry = {"axes": {"width": axes.width, "height": axes.height, "min_width_mm": axes.min_width_mm,
                              "max_width_mm": axes.max_width_mm,
                              "x": "the filtered shadow value in [0, 1] (0 in full shadow); "
                                   "column j holds j/(width-1)",
                              "y": "penumbra width w (mm) / Scatter Scale, log scale: row i holds "
                                   "min_width_mm * (max_width_mm/min_width_mm)^(i/(height-1))",
                              "texcoords": "u = (0.5 + x*(width-1))/width, v = (0.5 + y*(height-1))/height, "
                                           "bilinear, clamp to edge"},
                     "channels": "RGB: the shadow after the profile scattered light across its edge",
                     "row_order": LUT_ROWS}
            extras["shadow_lut"] = entry
            maps.append(("shadow_lut", image, 3, "shadow_lut", "uri"))
        elif "lut" not in extras:
            width, height = image.size
            radius = _key_radius(key) or float(options.min_radius_mm)
            axes = lut_core.LutAxes(int(width), int(height), radius)
            model = "file" if key.startswith("file:") else key.split(":")[0]
            entry = {"model": model, "axes": axes.to_dict(),
                     "channels": "RGB: D(N.L, curvature) per colour channel, each channel with its own "
                                 "softened normal",
                     "lookup": "s = clamp(curvature_per_mm * scatter_scale * min_radius_mm, 0, 1) "
                               "(the Scatter Scale widens the profile: the LUT at k x the curvature)",
                     "row_order": LUT_ROWS}
            extras["lut"] = entry
            maps.append(("lut", image, 3, "lut", "uri"))
    # The volume's attenuation follows the material's transmittance (its exponential tail), at the
    # constant albedo when there is one (a texture: the model's default albedo).
    constant_albedo = albedo[:3] if albedo is not None else None
    lengths = transmission_core.tail_geometry(constant_albedo, profile or transmission_core.DEON_SKIN,
                                              max(float(extras.get("scatter_scale") or 1.0), 1e-3))["length"]
    return SkinMaterialInfo(roughness=unlinked("Specular Roughness"),
                            specular_intensity=unlinked("Specular Intensity"),
                            ior=ior, albedo=albedo, extras=extras, maps=maps,
                            diffusion_lengths_mm=tuple(float(x) for x in lengths))


def transmission_extras() -> dict:
    """The transmittance model a reader evaluates at each pixel (``core.transmission``): from the filtered
    code c, u = c ^ (code_mm x inverse_length(A) / (mean_distance_mm x Scatter Scale)) and T = min(C1 u /
    (1 - C2 u^2), 1) per channel, each constant a polynomial (highest power first) in the pixel's albedo A
    clamped to ``albedo_range``; times the far face's irradiance saturate((wrap - N.L) / (1 + wrap))."""
    return {"model": "slab diffusion, Cycles' calibrated walk (docs/transmission.md)",
            "code_mm": float(thickness_core.THICKNESS_CODE_MM),
            "albedo_range": [transmission_core.TAIL_ALBEDO_MIN, transmission_core.TAIL_ALBEDO_MAX],
            "polynomials": {key: [float(c) for c in coeffs] for key, coeffs in transmission_core.TAIL_FITS.items()},
            "wrap": float(transmission_core.DEFAULT_WRAP)}


def _thickness_encoding(record, image) -> str:
    """The thickness map's encoding as the material reads it (the image's stamp, else the record's key;
    "mm" for a bake from before the code); an encoding this version cannot read is passed on as it is,
    and the volume is then left out with a warning (``thickness_mm`` gives None)."""
    try:
        return transmission_module.thickness_encoding(record, image) or "mm"
    except SkinShadingError:
        stamped = image.get(transmission_module.THICKNESS_ENCODING_KEY) if image is not None else None
        return str(stamped if stamped is not None else (record or {}).get("thickness_encoding"))


def thickness_mm(texels, encoding: str):
    """The thickness in mm (float64) of thickness-map ``texels`` written in ``encoding`` ("mm", or the
    code exp(-d/<d0>mm): d = -d0 ln c, c <= 0 reads NO_HIT_MM); None for an encoding not known here."""
    values = np.asarray(texels, dtype=np.float64)
    if encoding == "mm":
        return values
    if encoding != thickness_core.THICKNESS_ENCODING:
        return None
    return np.minimum(thickness_core.decode_thickness(values), NO_HIT_MM)


def _bake_record(material):
    """(object, record) of the bake behind ``material``'s maps, else the first user's, else (None, None)."""
    names = {image.name for image in _tree_images(material.node_tree)}
    fallback = (None, None)
    for ob in _users(material):
        record = surface.baked_record(ob)
        if record is None:
            continue
        if names & set([record.get("curvature_image"), record.get("thickness_image")]
                       + list(record.get("normal_images") or [])):
            return ob, record
        fallback = fallback if fallback[0] is not None else (ob, record)
    return fallback


# -- the exporter's hook -------------------------------------------------------------------------

def _extension(name, data):
    from io_scene_gltf2.io.com.gltf2_io_extensions import Extension

    return Extension(name, data, False)


class SkinGltfExtension:
    """The glTF exporter's user extension (one instance per export; see the module docstring)."""

    def __init__(self):
        request = _REQUESTS[-1]
        self.request = ExportRequest(request.maps_format, request.overwrite_maps, request.write_maps)
        self.report = ExportReport()
        LAST_REPORT[0] = self.report
        self._switched = []  # (the Cycles output, the output that was active, the Cycles output's target)
        self._began = False
        self._finished = False
        self._planned = []  # dicts: path, pixels, mode, mark, gltf_material, section
        self._names = set()
        self._tangents_warned = False

    # The first hook the exporter calls: 5.0 calls pre_export_hook; 4.2 has none, gather_asset_hook
    # comes first there (the asset is gathered before any material).
    def pre_export_hook(self, export_settings):
        self._begin(export_settings)

    def gather_asset_hook(self, asset, export_settings):
        self._begin(export_settings)

    def _begin(self, export_settings):
        if self._began:
            return
        self._began = True
        self.report.filepath = str(export_settings.get("gltf_filepath", ""))
        for material in bpy.data.materials:
            if not surface.is_skin(material) or material.node_tree is None:
                continue
            output = material.node_tree.nodes.get(CYCLES_OUTPUT)
            if output is None or output.type != "OUTPUT_MATERIAL":
                continue
            if output.is_active_output and output.target == EXPORT_TARGET:
                continue
            active = next((n for n in material.node_tree.nodes
                           if n.type == "OUTPUT_MATERIAL" and n.is_active_output), None)
            # 5.2: the exporter's InlineShaderNodes keeps only the output targeted at All (the
            # module docstring); the 4.2 and 5.0 exporters read the active output whatever its target.
            self._switched.append((output, active, output.target))
            output.target = EXPORT_TARGET
            output.is_active_output = True

    def _restore(self):
        for output, active, target in reversed(self._switched):
            try:
                output.target = target
                if active is not None:
                    active.is_active_output = True
                else:
                    output.is_active_output = False
            except ReferenceError:  # the material went away during the export
                pass
        self._switched = []

    def gather_material_hook(self, gltf_material, blender_material, export_settings):
        self._begin(export_settings)
        info = describe(blender_material)
        if info is None:
            return
        self.report.materials.append(blender_material.name)
        self._fix_pbr(gltf_material, info, blender_material, export_settings)
        extras = gltf_material.extras if isinstance(gltf_material.extras, dict) else {}
        extras = {k: v for k, v in extras.items() if not k.startswith(INTERNAL_PREFIX)}
        block = json.loads(json.dumps(info.extras))  # a copy: the maps' entries are filled in below
        extras[EXTRAS_KEY] = block
        gltf_material.extras = extras
        self._add_volume(gltf_material, info, blender_material, export_settings)
        if not export_settings.get("gltf_tangents", True) and not self._tangents_warned:
            self._tangents_warned = True
            self._warn(export_settings, "the export has no tangents: the normal map and the softened normals are "
                                        "tangent-space maps in Blender's MikkTSpace frame, so an engine that makes "
                                        "its own tangents shades them differently; tick Data > Mesh > Tangents")
        if self.request.write_maps:
            self._plan_maps(gltf_material, block, info, blender_material, export_settings)
        else:
            for section in ("softened_normals", "lut", "shadow_lut", "thickness"):
                block.pop(section, None)
            for key in ("uv_map", "texCoord", "channels"):
                block["curvature"].pop(key, None)

    def _fix_pbr(self, gltf_material, info, blender_material, export_settings):
        from io_scene_gltf2.io.com import gltf2_io

        pbr = gltf_material.pbr_metallic_roughness
        if pbr is None:
            pbr = gltf_material.pbr_metallic_roughness = gltf2_io.MaterialPBRMetallicRoughness(
                base_color_factor=None, base_color_texture=None, extensions=None, extras=None,
                metallic_factor=None, metallic_roughness_texture=None, roughness_factor=None)
        if info.albedo is not None:
            rgba = [min(max(float(c), 0.0), 1.0) for c in info.albedo[:3]] + [1.0]
            pbr.base_color_factor = None if rgba == [1.0, 1.0, 1.0, 1.0] else rgba
        elif pbr.base_color_texture is None:
            self._warn(export_settings, f"'{blender_material.name}': the exporter found no albedo texture")
        if pbr.metallic_roughness_texture is None:
            pbr.metallic_factor = 0.0
        if info.roughness is not None:
            pbr.roughness_factor = float(info.roughness)
        group = surface.group_node(blender_material)
        normal = group.inputs.get("Normal") if group is not None else None
        if normal is not None and normal.is_linked and gltf_material.normal_texture is None:
            self._warn(export_settings, f"'{blender_material.name}': the exporter found no normal texture")
        gltf_material.emissive_texture = None
        gltf_material.emissive_factor = None
        extensions = gltf_material.extensions if isinstance(gltf_material.extensions, dict) else {}
        extensions.pop("KHR_materials_emissive_strength", None)
        if info.specular_intensity is not None:
            old = extensions.get("KHR_materials_specular")
            data = getattr(old, "extension", None)
            data = dict(data) if isinstance(data, dict) else {}
            intensity = max(float(info.specular_intensity), 0.0)
            data["specularFactor"] = min(intensity, 1.0)
            if intensity > 1.0:
                data["specularColorFactor"] = [intensity] * 3
            else:
                data.pop("specularColorFactor", None)
            extensions["KHR_materials_specular"] = _extension("KHR_materials_specular", data)
            extensions["KHR_materials_ior"] = _extension("KHR_materials_ior", {"ior": float(info.ior)})
        gltf_material.extensions = extensions or None

    def _add_volume(self, gltf_material, info, blender_material, export_settings):
        """KHR_materials_volume and KHR_materials_diffuse_transmission from the thickness map (the
        module docstring); nothing, with a warning, when the map cannot be read."""
        entry = info.extras.get("thickness")
        image = next((image for kind, image, *_ in info.maps if kind == "thickness"), None)
        if entry is None or image is None:
            return
        owner, record = _bake_record(blender_material)
        volume = volume_fields(image, entry, record, owner, info.diffusion_lengths_mm)
        if isinstance(volume, str):
            self._warn(export_settings, f"'{blender_material.name}': no KHR_materials_volume: {volume}")
            return
        for note in volume["notes"]:
            self._warn(export_settings, f"'{blender_material.name}': {note}")
        from io_scene_gltf2.io.com import gltf2_io

        texture = gltf2_io.Texture(extensions=None, extras=None, name=None, sampler=None,
                                   source=_embedded_png(volume["png"], f"{_safe(blender_material.name)}_volume_thickness",
                                                        export_settings))
        extensions = gltf_material.extensions if isinstance(gltf_material.extensions, dict) else {}
        # Blender's exporter drops KHR_materials_volume from a material without KHR_materials_transmission
        # (its __check_volume, after every hook); the extension allows diffuse transmission instead, but the
        # exporter does not know that.  transmissionFactor 0 says what skin is: no refraction through it.
        # (The exporter may have gathered an empty one from the Cycles BSDF's Transmission Weight 0, which
        # it then drops as empty.)
        old = getattr(extensions.get("KHR_materials_transmission"), "extension", None)
        data = dict(old) if isinstance(old, dict) else {}
        data.setdefault("transmissionFactor", 0.0)
        extensions["KHR_materials_transmission"] = _extension("KHR_materials_transmission", data)
        extensions["KHR_materials_volume"] = _extension("KHR_materials_volume", {
            "thicknessFactor": volume["thickness_factor"],
            "thicknessTexture": gltf2_io.TextureInfo(extensions=None, extras=None, index=texture,
                                                     tex_coord=entry["texCoord"] or None),
            "attenuationDistance": volume["attenuation_distance"],
            "attenuationColor": volume["attenuation_color"]})
        transmission = {"diffuseTransmissionFactor": DIFFUSE_TRANSMISSION_FACTOR}
        pbr = gltf_material.pbr_metallic_roughness
        if pbr is not None and pbr.base_color_texture is not None:
            albedo = pbr.base_color_texture  # the same texture object: one texture in the file
            transmission["diffuseTransmissionColorTexture"] = gltf2_io.TextureInfo(
                extensions=None, extras=None, index=albedo.index, tex_coord=albedo.tex_coord)
        if pbr is not None and pbr.base_color_factor is not None:
            transmission["diffuseTransmissionColorFactor"] = [float(c) for c in pbr.base_color_factor[:3]]
        extensions["KHR_materials_diffuse_transmission"] = _extension("KHR_materials_diffuse_transmission",
                                                                      transmission)
        gltf_material.extensions = extensions

    def _warn(self, export_settings, message):
        self.report.warnings.append(message)
        log = export_settings.get("log")
        if log is not None:
            log.warning(f"Skin Shading: {message}")

    def _error(self, export_settings, message):
        self.report.errors.append(message)
        log = export_settings.get("log")
        if log is not None:
            log.error(f"Skin Shading: {message}")

    # -- sidecar files -------------------------------------------------------------------------

    def _plan_maps(self, gltf_material, block, info, blender_material, export_settings):
        gltf_path = Path(export_settings["gltf_filepath"])
        folder = Path(export_settings.get("gltf_filedirectory") or gltf_path.parent)
        ext, label = MAPS_FORMATS[self.request.maps_format]
        block["files"] = {"format": label, "colorspace": COLORSPACE, "row_order": FILE_ROWS}
        tiled = sorted({image.name for _, image, *_ in info.maps if image.source == "TILED"})
        if tiled:
            # A sidecar is one image, and Blender's Python reaches only a UDIM image's first tile.
            self._error(export_settings, f"'{blender_material.name}': {', '.join(repr(n) for n in tiled)} "
                                         f"{'is a UDIM image' if len(tiled) == 1 else 'are UDIM images'}: a glTF "
                                         "sidecar holds one image, so those maps are not exported; bake through a "
                                         "UV map inside tile 1001 for glTF, or take the tiles from the bake's own "
                                         "files (python -m skin_shading bake --out)")
        for kind, image, channels, section, key in info.maps:
            entry = block.get(section)
            if entry is None:  # dropped: another of its maps had no pixels
                continue
            tiled = image.source == "TILED"
            pixels = None if tiled else _pixels(image, channels)
            if not tiled and (pixels is None or not np.all(np.isfinite(pixels))):
                self._warn(export_settings, f"'{blender_material.name}': the image '{image.name}' has no "
                                            f"usable pixels: its {section} map is not exported")
            if pixels is None or not np.all(np.isfinite(pixels)):
                if section == "curvature":
                    for name in ("uri", "uv_map", "texCoord", "channels"):
                        entry.pop(name, None)
                else:
                    block.pop(section)
                self._planned = [p for p in self._planned
                                 if not (p["gltf_material"] is gltf_material and p["section"] == section)]
                continue
            mark = {"gltf": gltf_path.name, "material": blender_material.name, "map": kind}
            base = f"{gltf_path.stem}_{_safe(blender_material.name)}_{kind}"
            map_ext = ext
            if section == "thickness":
                # Millimetres up to 100 are no [0, 1] value: float EXR whatever the other maps are.
                map_ext, entry["format"] = MAPS_FORMATS["exr"] if entry.get("encoding") == "mm" else (ext, label)
            path, mode = self._choose_path(folder, base, map_ext, gltf_path.name, export_settings)
            entry[key] = path.name
            self._planned.append({"path": path, "pixels": pixels, "mode": mode, "mark": mark,
                                  "gltf_material": gltf_material, "section": section})

    def _choose_path(self, folder, base, ext, gltf_name, export_settings):
        index = 0
        while True:
            path = folder / f"{base}{'' if index == 0 else f'-{index}'}{ext}"
            index += 1
            if path.name in self._names:
                continue
            if not path.exists() and not path.is_symlink():
                mode = "new"
            elif path.is_file() and (self.request.overwrite_maps or _is_own_sidecar(path, gltf_name)):
                mode = "replace"
            else:
                self.report.kept.append(str(path))
                self._warn(export_settings, f"kept {path} (not a sidecar of {gltf_name}): the map goes to "
                                            f"the next free name")
                continue
            self._names.add(path.name)
            return path, mode

    def gather_gltf_extensions_hook(self, gltf, export_settings):
        self._finish(export_settings)

    def post_export_hook(self, export_settings):  # 5.0; 4.2 ends with gather_gltf_extensions_hook
        self._finish(export_settings)

    def _finish(self, export_settings):
        if self._finished:
            return
        self._finished = True
        try:
            self._write(export_settings)
        finally:
            self._restore()

    def _write(self, export_settings):
        if not self._planned:
            return
        from ..core import imagefile

        images.expose_openimageio()
        created = []
        try:
            for item in self._planned:
                path = item["path"]
                replace = item["mode"] == "replace"
                gltf_name = item["mark"]["gltf"]
                if replace and not self.request.overwrite_maps and not _is_own_sidecar(path, gltf_name):
                    raise FileExistsError(f"{path} changed during the export and is no longer a sidecar of "
                                          f"{gltf_name}: not replaced")
                imagefile.write_image(path, item["pixels"], overwrite=replace, colorspace="Non-Color",
                                      metadata={SIDECAR_MARK: json.dumps(item["mark"], sort_keys=True),
                                                "skin_shading:map": item["mark"]["map"]})
                if not replace:
                    created.append(path)
                self.report.files.append(str(path))
        except Exception as ex:  # OSError, ValueError, OIIO's errors: the glTF must not name the files
            for path in created:
                path.unlink(missing_ok=True)
            self.report.files = []
            for gltf_material in {id(p["gltf_material"]): p["gltf_material"] for p in self._planned}.values():
                extras = gltf_material.extras if isinstance(gltf_material.extras, dict) else {}
                extras.pop(EXTRAS_KEY, None)
                gltf_material.extras = extras or None
            where = export_settings.get("gltf_filepath")
            self._error(export_settings, f"cannot write the skin maps beside {where}: {ex}; the materials "
                                         "were exported without them")


def volume_fields(image, entry, record, owner, diffusion_lengths_mm):
    """KHR_materials_volume's values for the thickness map ``image`` (its extras ``entry``): a dict
    (``png`` bytes of the thickness texture, ``thickness_factor`` in the mesh's local units,
    ``attenuation_distance`` in world units, ``attenuation_color``, ``g`` the texture's values in [0, 1]
    with row 0 at the bottom, ``notes``), or a string saying why there is none."""
    if image.source == "TILED":  # Blender's Python reaches only the first tile of a UDIM image
        return f"the thickness image '{image.name}' is a UDIM image, and a glTF texture is one image"
    pixels = _pixels(image, 1)
    if pixels is None or not np.all(np.isfinite(pixels)):
        return f"the thickness image '{image.name}' has no usable pixels"
    d_mm = thickness_mm(pixels[..., 0], entry["encoding"])
    if d_mm is None:
        return f"the thickness map's encoding {entry['encoding']!r} is not one this version reads"
    mm_per_unit = float((record or {}).get("mm_per_unit") or 0.0)
    if not (np.isfinite(mm_per_unit) and mm_per_unit > 0):
        return "the bake records no millimetres per unit"
    notes = []
    # The bake measured d in world mm (world coordinates x mm per unit): the mesh's local units are
    # world units over the object's scale (its world matrix: parents included).
    scale = np.abs(np.array(owner.matrix_world.to_scale(), dtype=np.float64)) if owner is not None else np.ones(3)
    mean_scale = float(np.prod(scale) ** (1.0 / 3.0))
    if not mean_scale > 0:
        return "the object's scale is zero"
    if np.ptp(scale) > 1e-6 * mean_scale:
        notes.append(f"'{owner.name}' is scaled unevenly ({', '.join(f'{v:g}' for v in scale)}): "
                     f"KHR_materials_volume's thickness uses the mean scale {mean_scale:g}")
    g = np.clip(d_mm, 0.0, VOLUME_MAX_MM) / VOLUME_MAX_MM
    lengths = np.asarray(diffusion_lengths_mm, dtype=np.float64)
    longest = float(lengths.max())
    return {"png": _png_grey8(g), "g": g, "thickness_factor": VOLUME_MAX_MM / (mm_per_unit * mean_scale),
            "attenuation_distance": longest / mm_per_unit,
            "attenuation_color": [float(np.exp(-longest / length)) for length in lengths], "notes": notes}


def _png_grey8(values) -> bytes:
    """An 8-bit greyscale PNG of ``values`` in [0, 1] (H, W), row 0 at the bottom (as Blender's pixels):
    the file's top row is the last."""
    import struct
    import zlib

    codes = np.round(np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)[::-1]
    height, width = codes.shape
    raw = b"".join(b"\x00" + row.tobytes() for row in codes)  # filter type 0 (none) on every row

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)  # 8 bits, greyscale, no interlace
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9))
            + chunk(b"IEND", b""))


def _embedded_png(data: bytes, name: str, export_settings):
    """A glTF image of the PNG ``data``: in the binary buffer of a .glb, a file beside a .gltf (the
    exporter's own classes, named differently from 5.0 on)."""
    from io_scene_gltf2.io.com import gltf2_io

    try:
        from io_scene_gltf2.io.exp import binary_data, image_data
    except ImportError:  # 4.2
        from io_scene_gltf2.io.exp import gltf2_io_binary_data as binary_data, gltf2_io_image_data as image_data
    if export_settings.get("gltf_format") == "GLTF_SEPARATE":
        image = image_data.ImageData(data=data, mime_type="image/png", name=name)
        try:  # 5.x names the file when the image is gathered (4.2 when it is written)
            from io_scene_gltf2.blender.exp.material.image import set_real_uri
        except ImportError:
            set_real_uri = None
        if set_real_uri is not None:
            set_real_uri(image, export_settings)
        return gltf2_io.Image(buffer_view=None, extensions=None, extras=None, mime_type="image/png", name=name,
                              uri=image)
    return gltf2_io.Image(buffer_view=binary_data.BinaryData(data=data), extensions=None, extras=None,
                          mime_type="image/png", name=name, uri=None)


def _is_own_sidecar(path: Path, gltf_name: str) -> bool:
    """Whether ``path`` carries this module's mark for the glTF file ``gltf_name``."""
    from ..core import imagefile

    try:
        images.expose_openimageio()
        mark = imagefile.read_metadata(path).get(SIDECAR_MARK)
        return isinstance(mark, str) and json.loads(mark).get("gltf") == gltf_name
    except Exception:  # unreadable, not an image, no OpenImageIO: not ours
        return False


# -- one call for scripts -------------------------------------------------------------------------

def export_gltf(path, objects=None, *, maps_format="png", overwrite_maps=False, write_maps=True,
                **exporter_options) -> ExportReport:
    """Export ``objects`` (default: the whole scene) to ``path`` (.glb binary, .gltf with separate
    files) with the skin materials as the module docstring describes; returns the hook's report.

    ``exporter_options`` go to ``bpy.ops.export_scene.gltf`` (``export_extras``, ``export_tangents``
    and ``export_cameras`` default to True: the normal map and the softened normals are tangent-space
    maps in Blender's MikkTSpace frame, which the mesh's own tangents carry, and the viewer starts from
    the scene's camera);
    ``maps_format`` 'png' (16-bit) or 'exr'; ``overwrite_maps`` replaces any file with a sidecar's
    name.  The glTF add-on is enabled if needed, and the hook is used even when this package was
    imported as a plain module rather than enabled as an add-on.  Raises ``SkinShadingError`` when
    the export or a sidecar fails.
    """
    import addon_utils

    if maps_format not in MAPS_FORMATS:
        raise SkinShadingError(f"maps_format must be one of {', '.join(MAPS_FORMATS)}, got {maps_format!r}")
    path = Path(path)
    if path.suffix.lower() not in (".glb", ".gltf"):
        raise SkinShadingError(f"{path}: export to a .glb or a .gltf file")
    if not path.parent.is_dir():
        raise SkinShadingError(f"cannot export {path}: the folder {path.parent} does not exist")
    options = {"export_format": "GLB" if path.suffix.lower() == ".glb" else "GLTF_SEPARATE",
               "export_extras": True, "export_tangents": True, "export_cameras": True, **exporter_options,
               "filepath": str(path)}
    prefs = bpy.context.preferences
    if "io_scene_gltf2" not in prefs.addons:
        addon_utils.enable("io_scene_gltf2", default_set=False)
    package = __package__.rsplit(".", 1)[0]  # skin_shading, or bl_ext.<repo>.skin_shading
    added = None
    if not any(name == package for name in prefs.addons.keys()):
        added = prefs.addons.new()
        added.module = package
    view_layer = bpy.context.view_layer
    selection = None
    if objects is not None:
        objects = list(objects)
        selection = [(ob, ob.select_get()) for ob in view_layer.objects]
        for ob in view_layer.objects:
            ob.select_set(ob in objects)
        options["use_selection"] = True
    _REQUESTS.append(ExportRequest(maps_format, bool(overwrite_maps), bool(write_maps)))
    LAST_REPORT[0] = None
    try:
        result = bpy.ops.export_scene.gltf(**options)
    except RuntimeError as ex:
        raise SkinShadingError(f"the glTF export of {path} failed: {ex}") from ex
    finally:
        _REQUESTS.pop()
        if added is not None:
            prefs.addons.remove(added)
        if selection is not None:
            for ob, selected in selection:
                ob.select_set(selected)
    report = LAST_REPORT[0] or ExportReport(filepath=str(path))
    if result != {"FINISHED"}:
        raise SkinShadingError(f"the glTF export of {path} did not finish ({', '.join(result)})")
    if report.errors:
        raise SkinShadingError("; ".join(report.errors))
    return report
