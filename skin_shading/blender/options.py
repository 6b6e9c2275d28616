"""A skin material's settings: what it is built from, stored on the material itself.

The settings that change what the material's tree is made of (the model, the forced effects, the
LUT, the specular model, the profile) live in one JSON custom property on the material
(``skin_shading_options``), so every material has its own and a file opened without the extension
keeps them.  The panel edits them through ``material.skin_shading`` (``ui/props.py``), whose
properties read and write this record.  The live look controls are not here: they are the input
values of the material's group node (``node_groups/skin_material.py``).

The scene's ``scene.skin_shading`` holds only the defaults a new skin material starts from.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields

from ..core import profile as profile_core
from ..errors import SkinShadingError

#: Custom property on the skin material: the JSON of its ``SkinOptions``.
OPTIONS_KEY = "skin_shading_options"

MODELS = ("AUTO", "PRE_INTEGRATED", "WRAP")
SPECULAR_MODELS = ("PHYSICAL", "PAPER")
LUT_MODELS = ("ring", "sphere")
#: How the shading group reads the LUT (``skin_shading.core.lut_fit.SAMPLINGS``).
LUT_SAMPLINGS = ("bilinear4", "linear", "shared_gb", "analytic")
PROFILES = ("DEON", "JENSEN_SKIN1", "JENSEN_SKIN2", "CUSTOM")


@dataclass
class SkinOptions:
    """Settings of one skin material (units: pixels, texels, mm)."""

    model: str = "AUTO"  # AUTO picks wrap lighting below lod_pixels on screen
    lod_pixels: float = 96.0
    lod_during_animation: bool = False  # let the level of detail switch during playback and animation renders
    light: str | None = None  # the only light (its object's name), or None: every light reaching the object
    overrides: dict = field(default_factory=dict)  # effect -> True / False (forced on / off)
    lut_size: int = 256
    lut_model: str = "ring"
    min_radius_mm: float = 1.0
    lut_path: str | None = None  # a LUT file instead of a generated one
    lut_sampling: str = "bilinear4"  # bilinear4, linear, shared_gb or analytic (core.lut_fit)
    specular: str = "PHYSICAL"  # PHYSICAL (GGX lobes, world reflections) or PAPER (Blinn-Phong)
    profile: str = "DEON"
    custom_radius_mm: tuple = (1.12, 0.26, 0.17)  # RGB scatter distances (the Principled BSDF's radius)

    def to_json(self) -> str:
        data = asdict(self)
        data["custom_radius_mm"] = list(self.custom_radius_mm)
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict) -> SkinOptions:
        """Options from stored data, tolerant of older records (unknown keys ignored, missing keys
        defaulted; the previous release stored ``keep_render_passes`` and ``curvature_per_mm`` here)."""
        known = {f.name for f in fields(cls)}
        options = cls(**{k: v for k, v in data.items() if k in known and (v is not None or k in ("light", "lut_path"))})
        options.overrides = dict(options.overrides or {})
        if data.get("keep_render_passes"):
            options.overrides.setdefault("dithered", True)
        options.custom_radius_mm = tuple(float(x) for x in options.custom_radius_mm)
        return options


def read(material) -> SkinOptions | None:
    """The material's stored options, or None when it has none (not a skin material)."""
    text = material.get(OPTIONS_KEY) if material is not None else None
    if not text:
        return None
    try:
        data = json.loads(text)
    except (TypeError, ValueError):
        return SkinOptions()
    return SkinOptions.from_dict(data if isinstance(data, dict) else {})


def write(material, options: SkinOptions) -> None:
    material[OPTIONS_KEY] = options.to_json()


def from_scene(settings) -> SkinOptions:
    """A new skin material's options: the scene's defaults (``scene.skin_shading``), or the built-in
    defaults when the add-on is not registered (scripts calling the functions directly)."""
    options = SkinOptions()
    if settings is None:
        return options
    for name in ("model", "lod_pixels", "lut_size", "lut_model", "lut_sampling", "specular", "profile"):
        if hasattr(settings, name):
            setattr(options, name, getattr(settings, name))
    if hasattr(settings, "custom_radius_mm"):
        options.custom_radius_mm = tuple(settings.custom_radius_mm)
    return options


def profile_for(options: SkinOptions) -> profile_core.Profile:
    """The diffusion profile ``options`` names (a preset, or the custom scatter radius)."""
    if options.profile == "CUSTOM":
        try:
            return profile_core.burley_profile(options.custom_radius_mm)
        except ValueError as ex:
            raise SkinShadingError(f"custom scatter radius: {ex}") from ex
    if options.profile not in profile_core.PRESETS:
        raise SkinShadingError(f"unknown skin profile {options.profile!r}: use one of "
                               f"{', '.join([*profile_core.PRESETS, 'CUSTOM'])}")
    return profile_core.PRESETS[options.profile]
