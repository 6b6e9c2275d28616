"""The effects plan: which parts of the skin model a scene calls for, and why (no bpy).

``plan_effects`` maps a description of the object and its scene to the effects to simulate.
The material builder then generates only those effects' nodes.  Every decision carries its
reason, shown in the material panel and printed by the command line, and every effect can be
forced on or off (``overrides``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

#: Below this many pixels on screen (the object's projected diameter) the wrap-lighting look is
#: used: the paper's suggestion for crowds and level of detail.
DEFAULT_LOD_PIXELS = 96.0
#: The level of detail switches only this fraction past its size: to wrap lighting below
#: (1 - h) x the size, back above (1 + h) x, so a camera hovering at the size does not rebuild the
#: material (and make EEVEE recompile its shader) on every move.
LOD_HYSTERESIS = 0.2
#: Curvature is taken as constant when its 1st-99th percentile spread is within this fraction.
CONSTANT_CURVATURE_SPREAD = 0.1

#: A light counts as lighting the far side of a part that faces the camera when L.V < this at the object
#: (L towards the light, V towards the camera): the Skin Transmission group's wrap, below which a face
#: turned to the camera (N = V) gets back-side light, E = saturate((-N.L + wrap) / (1 + wrap)) > 0.
BACK_LIGHT_COS = 0.3
#: The transmission shows when the thin parts cover at least a square this fraction of the level-of-detail
#: size on a side (12 x 12 px = 144 px^2 at the default 96 px): their area on screen, not the object's size,
#: decides (``_decide_transmission``).  Scaled with the level-of-detail size, so a smaller size (the panel's,
#: or ``lod_pixels``) keeps the effect on smaller objects too, as it does the pre-integrated look.
THIN_PATCH_LOD_FRACTION = 1.0 / 8.0

#: How many lights the material scatters by default: the K strongest at the object (``select_lights``).
#: Each scattered light costs the material ~115 nodes after inlining, and EEVEE compiles them all.
DEFAULT_MAX_SCATTERED = 4
#: A light outside the scattered set takes the place of one inside only when its irradiance at the object
#: is more than this fraction above that one's, so two lights of near-equal strength do not swap (and
#: rebuild the material, which EEVEE recompiles) on every sync.
SCATTER_HYSTERESIS = 0.2
#: Rec. 709 luminance of a linear RGB colour (Blender's scene linear).
LUMINANCE = (0.2126, 0.7152, 0.0722)

#: The occluder-to-skin distance a softened light is sized for: the nose's shadow on the cheek (mm).
NOSE_SHADOW_MM = 25.0
#: EEVEE's 10-90 % penumbra width under a disc source of angular diameter theta is 0.49 h theta at an
#: occluder h above the surface (measured, TECHNICAL.md "EEVEE's penumbra is geometric").
PENUMBRA_10_90_PER_H_THETA = 0.49
#: A Gaussian edge response's 10-90 % width is 2 x 1.2816 sigma (the normal distribution's 90 % quantile).
GAUSSIAN_10_90_PER_SIGMA = 2.0 * 1.2815516
#: Shadow rays a sample that make each sample's shadow fractional in steps the penumbra LUT moves: with r rays
#: a sample's shadow is k / r, and the LUT keeps S(0) = 0, S(1) = 1 and, by the symmetry of its smoothstep
#: edge and of the profile, S(1/2) = 1/2, so at 2 rays (0, 1/2, 1) it changes nothing (the head under a soft
#: key light, docs/texture_truth.md: frames within 2.4e-4 with it on and off).  3 is the fewest that acts.
SOFT_SHADOW_RAYS = 3


def red_scatter_width_mm(red_sigma_mm: float) -> float:
    """The 10-90 % width (mm) of a shadow edge blurred by the red profile, taken as one Gaussian of the
    profile's red per-axis spread (``Profile.per_axis_sigma_mm()[0]``; d'Eon skin: 1.18 mm -> 3.0 mm)."""
    return GAUSSIAN_10_90_PER_SIGMA * float(red_sigma_mm)


def soft_light_size(light_type: str, distance: float = 0.0, scatter_width_mm: float = 3.0,
                    occluder_mm: float = NOSE_SHADOW_MM) -> float:
    """The light size whose penumbra at the skin is as wide (10-90 %) as the red scattering.

    A disc light of angular diameter theta, seen from an occluder h above the skin, casts a penumbra of
    10-90 % width 0.49 h theta (EEVEE, measured), so theta = scatter_width / (0.49 h): h and the width in
    mm, theta in radians, independent of scene units.  A sun's ``angle`` is theta itself (returned in
    radians, at most pi, Blender's limit).  A point or spot light of radius R at ``distance`` D from the
    object subtends theta = 2 atan(R / D): R = D tan(theta / 2) (``shadow_soft_size``, in D's units, Blender
    units for the operator; D = 0 gives 0).  An area light of side s subtends about the same as a disc of
    diameter s: s = 2 D tan(theta / 2).  ``ValueError`` for an unknown type, a negative or non-finite
    distance or width, an occluder height <= 0, or a point/spot/area light that would have to fill a
    half-sphere (theta >= pi).
    """
    for value, what in ((distance, "distance"), (scatter_width_mm, "scatter width")):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"the {what} must be finite and >= 0, got {value}")
    if not (math.isfinite(occluder_mm) and occluder_mm > 0):
        raise ValueError(f"the occluder's height must be finite and > 0 (mm), got {occluder_mm}")
    theta = scatter_width_mm / (PENUMBRA_10_90_PER_H_THETA * occluder_mm)
    if light_type == "SUN":
        return min(theta, math.pi)
    if light_type not in ("POINT", "SPOT", "AREA"):
        raise ValueError(f"unknown light type {light_type!r}")
    if theta >= math.pi:
        raise ValueError(f"an occluder {occluder_mm:g} mm above the skin needs a light wider than "
                         "a half-sphere")
    radius = distance * math.tan(theta / 2)
    return 2 * radius if light_type == "AREA" else radius


EFFECTS = ("pre_integrated", "channel_normals", "curvature_texture", "shadows", "shadow_scatter", "transmission",
           "world_light", "specular_map", "bsdf_specular", "dithered")


@dataclass(frozen=True)
class LightDescription:
    name: str
    type: str  # SUN, POINT, SPOT, AREA
    casts_shadow: bool = True
    #: The smallest L.V over the frames looked at (L towards the light, V towards the camera, both at the
    #: object's centre; -1: straight behind the object, 1: at the camera); None: no camera, or not known.
    view_cos: float | None = None
    #: Its irradiance at the object (``irradiance_estimate``), what ranks the lights for the scattering;
    #: None: not known (ranked first).
    irradiance: float | None = None
    #: Forced into (True) or out of (False) the scattering; None: as its irradiance ranks it.
    force: bool | None = None


@dataclass(frozen=True)
class SceneDescription:
    """What the plan looks at. Sizes in pixels, curvature in 1/mm."""

    lights: tuple = ()
    shadows_enabled: bool = True  # the render engine's shadows (EEVEE: scene.eevee.use_shadows)
    shadow_rays: int = 1  # shadow rays per light and render sample (EEVEE: scene.eevee.shadow_ray_count)
    has_normal_map: bool = False
    has_baked_normals: bool = False
    has_specular_map: bool = False
    has_curvature_map: bool = False
    curvature_stats: dict | None = None  # skin_shading.core.curvature.curvature_stats of the bake
    constant_curvature_per_mm: float = 0.1
    world_light: bool = False
    projected_pixels: float | None = None  # None: no camera
    lod_pixels: float = DEFAULT_LOD_PIXELS
    current_pre_integrated: bool | None = None  # the look the material has now (None: a new material)
    hold_lod: bool = False  # playback or an animation render: keep the current look
    specular_map_alpha: bool = False  # the specular map has a meaningful alpha (the paper's shininess)
    raytracing: bool = False  # EEVEE's ray tracing (reflections, refraction) is on
    reflective_surfaces: tuple = ()  # names of visible surfaces that reflect or refract the skin
    passes: tuple = ()  # render passes the view layer asks of the skin (its AOVs, data passes)
    bsdf_specular: bool = False  # the material asks for the physical specular (GGX lobes), not the paper's
    world_uniform: bool = True  # the world is one constant colour (False: a texture or a node tree feeds it)
    has_thickness_map: bool = False  # the bake has a thickness map (mm)
    # The bake's thickness statistics (min, median, max, fraction_below_3mm, thin_area_fraction, ...).
    thickness_stats: dict | None = None
    light_frames: str = ""  # which frames the lights' view_cos were taken over ("" : the current frame)
    current_transmission: bool | None = None  # whether the material simulates transmission now (None: new)
    max_scattered: int = DEFAULT_MAX_SCATTERED  # K: the material scatters the K strongest lights
    current_scattered: tuple | None = None  # the lights the material scatters now (None: new): the hysteresis
    only_light: str | None = None  # Scatter Only: the one light that scatters (every other: EEVEE's lighting)


@dataclass(frozen=True)
class Effect:
    name: str
    enabled: bool
    reason: str
    forced: bool = False


@dataclass(frozen=True)
class LightChoice:
    """Whether one light scatters (its own Skin Light, shading and mix groups) or reaches the skin through
    EEVEE's lighting only, and why."""

    name: str
    scattered: bool
    reason: str
    forced: bool = False
    rank: int | None = None  # 1: the strongest at the object (None: no estimate)
    share: float | None = None  # its fraction of all the lights' irradiance at the object


@dataclass(frozen=True)
class Plan:
    effects: dict = field(default_factory=dict)
    curvature_per_mm: float = 0.1
    lights: tuple = ()  # a LightChoice per light that reaches the object, strongest first

    def __getitem__(self, name) -> bool:
        return self.effects[name].enabled

    @property
    def scattered(self) -> tuple:
        """Names of the lights the material scatters."""
        return tuple(choice.name for choice in self.lights if choice.scattered)

    @property
    def unscattered(self) -> tuple:
        """Names of the lights that reach the skin through EEVEE's lighting only."""
        return tuple(choice.name for choice in self.lights if not choice.scattered)

    @property
    def reads_eevee(self) -> bool:
        """Whether the material reads EEVEE's lighting S (Diffuse BSDF -> Shader to RGB): for the shadows, the
        world, or the lights it does not scatter, which reach the skin only through S."""
        return self["shadows"] or self["world_light"] or bool(self.unscattered)

    def signature(self) -> str:
        """A short string that changes whenever the generated nodes would."""
        effects = ",".join(f"{n}={int(e.enabled)}" for n, e in sorted(self.effects.items()))
        return f"{effects},scattered={'/'.join(sorted(self.scattered))}"

    def lines(self) -> list[str]:
        out = []
        for name in EFFECTS:
            effect = self.effects[name]
            state = "on " if effect.enabled else "off"
            forced = " (forced)" if effect.forced else ""
            out.append(f"{state} {name.replace('_', ' ')}{forced}: {effect.reason}")
        for choice in self.lights:
            out.append(f"{'on ' if choice.scattered else 'off'} light {choice.name}: {choice.reason}")
        return out


def irradiance_estimate(kind, energy, color=(1.0, 1.0, 1.0), diffuse_factor=1.0, *, light_position=None,
                        light_axis=(0.0, 0.0, 1.0), spot_size=math.pi / 4, spot_blend=0.15, centre=(0.0, 0.0, 0.0),
                        radius=0.0) -> float:
    """A light's irradiance at an object, what ranks the lights for the scattering: on a surface facing the
    light at the object's centre, x the luminance of the light's colour x its Influence > Diffuse factor.

    - sun: its strength (W/m^2);
    - point and spot: P / (4 pi d^2), a spot x its cone (EEVEE's smoothstep blend, as the Skin Light group);
    - area: P cos(theta_e) / (pi d^2) (a Lambertian emitter's on-axis intensity is P / pi: four times a
      point light's, as the Skin Light group's constant has it), theta_e from the light's axis;

    that is pi x the radiance the material's Skin Light group gives at the centre.  d is the distance to the
    object's centre, at least the bounding sphere's ``radius`` (a light at or inside the object counts as on
    its surface), and a spot's cone and an area light's facing are taken at the point of the bounding sphere
    closest to the light's axis (the angle from the axis less the sphere's angular radius asin(r / d)), so a
    spot aimed at the object's edge still counts.  A spot or area light turned away from the whole sphere
    gives 0.  ``light_axis`` is the light's +Z (it shines along -Z; a sun's points towards the sun).
    """
    luminance = sum(c * w for c, w in zip(tuple(color)[:3], LUMINANCE))
    scale = max(float(energy), 0.0) * max(luminance, 0.0) * max(float(diffuse_factor), 0.0)
    if kind == "SUN":
        return scale
    if kind not in ("POINT", "SPOT", "AREA"):
        raise ValueError(f"unknown light type {kind!r}")
    to_light = [float(a) - float(b) for a, b in zip(light_position, centre)]
    d = math.sqrt(sum(x * x for x in to_light))
    radius = max(float(radius), 0.0)
    reach = max(d, radius, 1e-9)
    falloff = 1.0 / (reach * reach)
    if kind in ("SPOT", "AREA"):
        axis_length = math.sqrt(sum(float(x) ** 2 for x in light_axis))
        if d > 1e-12 and axis_length > 1e-12:
            cos_axis = sum(a * float(b) for a, b in zip(to_light, light_axis)) / (d * axis_length)
            angle = math.acos(max(-1.0, min(1.0, cos_axis)))
            spread = math.asin(min(radius / d, 1.0))
            cos_near = math.cos(max(angle - spread, 0.0))
        else:
            cos_near = 1.0  # the light at the object's centre
        if kind == "SPOT":
            cos_half = math.cos(float(spot_size) / 2.0)
            width = max((1.0 - cos_half) * float(spot_blend), 1e-6)
            t = max(0.0, min(1.0, (cos_near - cos_half) / width))
            falloff *= t * t * (3.0 - 2.0 * t)
        else:
            falloff *= max(cos_near, 0.0) * 4.0
    return scale * falloff / (4.0 * math.pi)


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def select_lights(scene: SceneDescription) -> tuple:
    """Which lights the material scatters: the ``max_scattered`` strongest by their irradiance at the object,
    a light forced in or out as forced (forced-in lights take their slots first), Scatter Only's light alone
    when ``only_light`` names one.  A light scattered now (``current_scattered``) keeps its place until one
    outside is more than ``SCATTER_HYSTERESIS`` stronger.  A light that lights nothing of the object (a spot
    or area light turned away) is not scattered.  The rest reach the skin through EEVEE's own lighting, and
    still enter the visibility estimate.  Returns a LightChoice per light, strongest first."""
    lights = list(scene.lights)
    if not lights:
        return ()
    known = [light.irradiance for light in lights if light.irradiance is not None]
    total = sum(max(e, 0.0) for e in known)
    # Ranked by irradiance (unknown first, as if strongest), ties by name: the same order on every sync.
    order = sorted(lights, key=lambda light: (light.irradiance is not None, -(light.irradiance or 0.0), light.name))
    rank = {light.name: index + 1 for index, light in enumerate(order)}

    def describe(light):
        if light.irradiance is None:
            return "no irradiance estimate"
        share = f"{100.0 * light.irradiance / total:.3g} % of the irradiance" if total > 0 else "no irradiance"
        return f"{_ordinal(rank[light.name])} strongest, {share}"

    def choice(light, scattered, reason, forced=False):
        share = light.irradiance / total if light.irradiance is not None and total > 0 else None
        return LightChoice(light.name, scattered, reason, forced, rank[light.name], share)

    only = scene.only_light
    if only is not None:
        return tuple(choice(light, light.name == only, f"scattered (Scatter Only; {describe(light)})"
                            if light.name == only else f"EEVEE's lighting only (Scatter Only names {only}; "
                                                       f"{describe(light)})", True) for light in order)

    limit = max(int(scene.max_scattered), 0)
    forced_in = [light for light in order if light.force is True]
    candidates = [light for light in order if light.force is None and (light.irradiance is None or light.irradiance > 0)]
    slots = max(limit - len(forced_in), 0)
    current = set(scene.current_scattered or ())

    def score(light):
        value = float("inf") if light.irradiance is None else light.irradiance
        return value * (1.0 + SCATTER_HYSTERESIS) if light.name in current else value

    chosen = sorted(candidates, key=lambda light: (-score(light), rank[light.name]))[:slots]
    chosen_names = {light.name for light in chosen}
    by_rank = candidates[:slots]  # without the hysteresis
    out = []
    for light in order:
        if light.force is True:
            out.append(choice(light, True, f"scattered (forced in; {describe(light)})", True))
        elif light.force is False:
            out.append(choice(light, False, f"EEVEE's lighting only (forced out; {describe(light)})", True))
        elif light.irradiance is not None and light.irradiance <= 0:
            out.append(choice(light, False, "EEVEE's lighting only (it lights nothing of the object: turned away "
                                            "or black)"))
        elif light.name in chosen_names and light in by_rank:
            out.append(choice(light, True, f"scattered ({describe(light)})"))
        elif light.name in chosen_names:
            displaced = [other.name for other in by_rank if other.name not in chosen_names]
            out.append(choice(light, True, f"scattered ({describe(light)}; kept: {', '.join(displaced)} is not "
                                           f"{100 * SCATTER_HYSTERESIS:g} % stronger)"))
        elif light in by_rank:
            kept = [other.name for other in chosen if other not in by_rank]
            out.append(choice(light, False, f"EEVEE's lighting only ({describe(light)}, but not "
                                            f"{100 * SCATTER_HYSTERESIS:g} % stronger than the scattered "
                                            f"{', '.join(kept)})"))
        elif slots == 0:
            reason = (f"no light scatters (0 scattered lights)" if limit == 0
                      else f"the {len(forced_in)} forced in fill the {limit} scattered")
            out.append(choice(light, False, f"EEVEE's lighting only ({reason}; {describe(light)})"))
        else:
            out.append(choice(light, False, f"EEVEE's lighting only (beyond the {limit} strongest: "
                                            f"{describe(light)})"))
    return tuple(out)


def plan_effects(scene: SceneDescription, overrides: dict | None = None) -> Plan:
    """The effects to simulate for ``scene``, each with its reason; ``overrides`` forces effects on or off."""
    overrides = dict(overrides or {})
    unknown = set(overrides) - set(EFFECTS)
    if unknown:
        raise ValueError(f"unknown effects {sorted(unknown)}; known: {', '.join(EFFECTS)}")
    effects = {}
    choices = select_lights(scene)
    scattered = {choice.name for choice in choices if choice.scattered}
    everything = scene
    # The shadows (the visibility for the scattering's correction) and the transmission are decided over the
    # lights that scatter: the others reach the skin through EEVEE's lighting, shadows included.
    scene = replace(scene, lights=tuple(light for light in scene.lights if light.name in scattered))

    def decide(name, enabled, reason):
        if name in overrides and overrides[name] is not None:
            forced = bool(overrides[name])
            effects[name] = Effect(name, forced, f"forced {'on' if forced else 'off'} (would be {'on' if enabled else 'off'}: {reason})", True)
        else:
            effects[name] = Effect(name, bool(enabled), reason)

    _decide_level_of_detail(scene, decide)

    if scene.has_baked_normals:
        decide("channel_normals", True, "baked red/green/blue softened normal maps")
    elif scene.has_normal_map:
        decide("channel_normals", True, "normal map: per-channel blend of detailed and smooth normals")
    else:
        decide("channel_normals", False, "no normal map: the smooth normal serves every channel (one LUT lookup)")

    stats = scene.curvature_stats
    curvature = scene.constant_curvature_per_mm
    if not scene.has_curvature_map:
        decide("curvature_texture", False, f"no baked curvature: constant {curvature:g} /mm")
    elif stats and stats.get("nearly_constant"):
        curvature = float(stats.get("p50", curvature))
        decide("curvature_texture", False, f"curvature nearly constant (p1-p99 within 10 %): constant {curvature:.4g} /mm")
    else:
        spread = f" ({stats['p1']:.3g}-{stats['p99']:.3g} /mm)" if stats else ""
        decide("curvature_texture", True, f"baked curvature varies{spread}")

    casting = [light.name for light in scene.lights if light.casts_shadow]
    if not everything.lights:
        decide("shadows", False, "no light reaches the object")
    elif not scene.lights:
        decide("shadows", False, "no light scatters: EEVEE's lighting carries every light with its shadows")
    elif not scene.shadows_enabled:
        decide("shadows", False, "the render engine's shadows are off")
    elif not casting:
        decide("shadows", False, "no light that reaches the object casts shadows")
    else:
        decide("shadows", True, f"shadow-casting lights: {', '.join(casting)}")

    if effects["shadows"].enabled and scene.shadow_rays >= SOFT_SHADOW_RAYS:
        decide("shadow_scatter", True, f"{scene.shadow_rays} shadow rays a sample: shadow edges scatter light, "
                                       "reddest first (Penner's penumbra LUT)")
    elif effects["shadows"].enabled and scene.shadow_rays > 1:
        decide("shadow_scatter", False, f"EEVEE traces {scene.shadow_rays} shadow rays a sample, so each sample's "
                                        "shadow is 0, 1/2 or 1, which the penumbra LUT leaves as they are: raise "
                                        f"Shadows > Rays to {SOFT_SHADOW_RAYS}-4 for shadow edges to scatter")
    elif effects["shadows"].enabled:
        # Each render sample sees a shadow of 0 or 1, which the LUT leaves as it is (S(0) = 0, S(1) = 1):
        # the penumbra appears only in the average over samples, after the LUT.
        decide("shadow_scatter", False, "EEVEE traces 1 shadow ray a sample, so each sample's shadow is 0 or 1 "
                                        "and the penumbra LUT changes nothing: raise Shadows > Rays "
                                        f"({SOFT_SHADOW_RAYS}-4) for shadow edges to scatter")
    else:
        decide("shadow_scatter", False, "no shadows: no shadow edges to scatter across")
    if effects["shadow_scatter"].enabled and not effects["shadows"].enabled:
        effects["shadow_scatter"] = Effect("shadow_scatter", False, "needs the shadows, which are off", True)
    _decide_transmission(scene, decide, bool(everything.lights))
    if effects["transmission"].enabled and not scene.has_thickness_map:
        effects["transmission"] = Effect("transmission", False, "needs a baked thickness map, which the object "
                                                                "has not: bake one", True)
    decide("world_light", scene.world_light,
           "the world lights the scene" if scene.world_light else "the world is black: no ambient light")
    if effects["shadows"].enabled and not effects["world_light"].enabled and scene.world_light:
        # EEVEE's diffuse lighting, which carries the shadows, carries the world too.
        effects["world_light"] = Effect("world_light", True, "on with the shadows: EEVEE's lighting carries both",
                                        effects["world_light"].forced)
    if not scene.has_specular_map:
        decide("specular_map", False, "no specular map: constant intensity and shininess")
    elif scene.specular_map_alpha:
        decide("specular_map", True, "the specular map's alpha sets the shininess (the paper's map)")
    else:
        decide("specular_map", True, "the specular map has no alpha of its own: its value sets the intensity")
    unscattered = [light.name for light in everything.lights if light.name not in scattered]
    _decide_bsdf_specular(scene, everything, effects, decide, unscattered)
    reads_eevee = effects["shadows"].enabled or effects["world_light"].enabled or bool(unscattered)
    if not reads_eevee:
        decide("dithered", True, "fully analytic (no EEVEE lighting read): EEVEE's deferred pipeline, Dithered")
    elif scene.passes:
        decide("dithered", True, f"the view layer asks for {', '.join(scene.passes)}: Blended surfaces write no passes")
    elif scene.raytracing and scene.reflective_surfaces:
        shown = ", ".join(scene.reflective_surfaces[:3]) + (" ..." if len(scene.reflective_surfaces) > 3 else "")
        decide("dithered", True, f"ray tracing is on and {shown} reflect or refract: the skin must show in them")
    elif effects["bsdf_specular"].enabled:
        decide("dithered", True, "the physical specular is an EEVEE BSDF, which the deferred pipeline (Dithered) "
                                 "lights cheaper than Blended's forward one")
    else:
        decide("dithered", False, "Blended without overlap: the same pixels, cheaper in EEVEE's forward pipeline")
    return Plan(effects, curvature, choices)


def _decide_bsdf_specular(scene: SceneDescription, everything: SceneDescription, effects: dict, decide,
                          unscattered: list) -> None:
    """Whether the physical specular is EEVEE's BSDF lobes (lit with every light, reflecting any world, in
    EEVEE's Dithered pipeline) or computed in the material (GGX per scattered light and a uniform world's
    reflection: no BSDF closure, so the material renders Blended, where its Shader to RGB costs a fraction
    of what it costs Dithered; ``python -m evaluation.bench_shading``)."""
    areas = [light.name for light in scene.lights if light.type == "AREA"]
    if not (everything.bsdf_specular and effects["pre_integrated"].enabled):
        decide("bsdf_specular", False, "no physical specular (the paper's Blinn-Phong or wrap lighting's, "
                                       "computed in the material)")
    elif unscattered:
        decide("bsdf_specular", True, f"lights outside the scattering ({', '.join(unscattered[:3])}"
                                      f"{' ...' if len(unscattered) > 3 else ''}) get their highlights from "
                                      "EEVEE's lobes")
    elif areas:
        decide("bsdf_specular", True, f"area lights ({', '.join(areas[:3])}) need EEVEE's area-light highlights")
    elif scene.world_light and not scene.world_uniform:
        decide("bsdf_specular", True, "the world has a texture: its reflections need EEVEE's lobes")
    elif scene.passes or (scene.raytracing and scene.reflective_surfaces):
        decide("bsdf_specular", True, "the material renders Dithered anyway (passes or ray-traced reflections), "
                                      "where EEVEE's lobes cost little")
    else:
        decide("bsdf_specular", False, "suns, points and spots and a uniform world: GGX computed in the material, "
                                       "which renders Blended (no BSDF closure)")
    if effects["bsdf_specular"].enabled and not (everything.bsdf_specular and effects["pre_integrated"].enabled):
        effects["bsdf_specular"] = Effect("bsdf_specular", False, "needs the physical specular of the "
                                                                  "pre-integrated look", True)


def _decide_transmission(scene: SceneDescription, decide, lit: bool = True) -> None:
    """Light through thin parts: a thickness map with thin parts, a light that can reach the far side of
    a part facing the camera, and thin parts that cover enough pixels on screen to show it.

    Their area on screen is estimated as the bake's ``thin_area_fraction`` (the share of the surface below
    3 mm, by area: ``core.thickness.thin_area_fraction``) times the object's projected area, the disc of its
    projected diameter (``projected_pixels``: pi/4 px^2, which the object's outline fills at most); it must
    reach a square ``THIN_PATCH_LOD_FRACTION`` of the level-of-detail size on a side, with the level of
    detail's 20 % hysteresis.  A bake recorded before that figure (no ``thin_area_fraction``) falls back to
    the object's projected diameter against the level-of-detail size, and the reason says so."""
    from .transmission import thin_parts, visible_texel_fraction

    if not scene.has_thickness_map:
        decide("transmission", False, "no baked thickness: nothing says where the skin is thin (bake the "
                                      "thickness map)")
        return
    thin, stats = thin_parts(scene.thickness_stats)
    stats = f" ({stats})" if stats else ""
    if thin is False:
        decide("transmission", False, f"the baked thickness has no thin parts{stats}: no light crosses")
        return
    if not scene.lights:
        decide("transmission", False, "no light scatters: EEVEE's lighting transmits nothing" if lit
               else "no light reaches the object")
        return
    frames = f" {scene.light_frames}" if scene.light_frames else ""
    known = [light for light in scene.lights if light.view_cos is not None]
    behind = [light for light in known if light.view_cos < BACK_LIGHT_COS]
    thin_text = f"thin parts{stats}" if thin else "thickness statistics missing: taken as thin"
    if known and not behind:
        shown = ", ".join(f"{light.name} {light.view_cos:.2f}" for light in known[:3])
        decide("transmission", False, f"every light is on the camera's side{frames} (L.V >= {BACK_LIGHT_COS:g} at "
                                      f"the object: {shown}): no light reaches the far side of what the camera sees")
        return
    px = scene.projected_pixels
    if px is not None:
        size, current = scene.lod_pixels, scene.current_transmission
        hysteresis = {True: 1.0 - LOD_HYSTERESIS, False: 1.0 + LOD_HYSTERESIS, None: 1.0}[current]
        fraction = thin_area_fraction(scene.thickness_stats)
        # The thin parts are those a back light visibly crosses (thin_parts): by texel below that thickness,
        # where the bake recorded it; the area below 3 mm is a floor (the by-texel share is a UV proxy).
        texels = visible_texel_fraction(scene.thickness_stats)
        if fraction is not None and texels is not None:
            fraction = max(fraction, texels)
        if fraction is None:  # a bake from before the area-weighted figure: the object's size decides
            seen = f"{px:.0f} px on screen"
            note = ("; the bake records no thin area (made before it was measured), so the object's size "
                    "decides: bake the thickness again")
            threshold, short = size * hysteresis, px < size * hysteresis
            low = f"{seen} < {threshold:.0f} px: thin parts cover too few pixels to show light through them{note}"
        else:
            object_px2 = math.pi / 4.0 * px * px
            thin_px2 = fraction * object_px2
            area = (f"about {thin_px2:.0f} px^2 on screen ({100.0 * fraction:.3g} % of the surface x "
                    f"{object_px2:.0f} px^2, {px:.0f} px across)")
            seen = f"thin parts cover {area}"
            note = ""
            threshold = (THIN_PATCH_LOD_FRACTION * size) ** 2 * hysteresis
            short = thin_px2 < threshold
            low = f"{seen} < {threshold:.0f} px^2: too few pixels to show light through them"
        if scene.hold_lod and current is not None:
            decide("transmission", current, f"{seen}, but the transmission is held during playback and animation "
                                            f"renders{note}")
            return
        if short:
            decide("transmission", False, low)
            return
        if fraction is not None:
            thin_text = f"{thin_text}, covering {area}"
        else:
            thin_text = f"{thin_text}{note}"
    if behind:
        lit = ", ".join(f"{light.name} (L.V {light.view_cos:.2f})" for light in behind[:3])
        decide("transmission", True, f"{thin_text}; lit from behind{frames}: {lit}")
    else:
        decide("transmission", True, f"{thin_text}; no camera to tell the far side: every light may light it")


def thin_area_fraction(stats) -> float | None:
    """The bake's ``thin_area_fraction`` (0-1) from its thickness statistics, or None (an older bake, or not
    a number)."""
    value = stats.get("thin_area_fraction") if isinstance(stats, dict) else None
    if isinstance(value, bool):
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) and 0.0 <= value <= 1.0 else None


def _decide_level_of_detail(scene: SceneDescription, decide) -> None:
    """Pre-integrated or wrap lighting by the size on screen, with hysteresis around the size."""
    px, size, current = scene.projected_pixels, scene.lod_pixels, scene.current_pre_integrated
    if px is None:
        decide("pre_integrated", True, "no active camera: full pre-integrated look")
        return
    if scene.hold_lod and current is not None:
        decide("pre_integrated", current, f"{px:.0f} px on screen, but the look is held during playback and "
                                          "animation renders")
        return
    low, high = size * (1.0 - LOD_HYSTERESIS), size * (1.0 + LOD_HYSTERESIS)
    threshold = {True: low, False: high, None: size}[current]
    if px < threshold:
        decide("pre_integrated", False,
               f"{px:.0f} px on screen < {threshold:.0f} px: wrap lighting is the level-of-detail look")
    else:
        decide("pre_integrated", True, f"{px:.0f} px on screen >= {threshold:.0f} px: pre-integrated look")
