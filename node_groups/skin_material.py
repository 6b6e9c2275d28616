"""Skin Material: the whole skin material, as two recorded graphs.

``build(g, params)`` records the material's own group, ``Skin Material · <material>``: everything
the skin computes, for the lights the effects plan chose.  ``build_tree(g, params)`` records the
material's top-level tree around it: the user's textures feeding the group, an EEVEE output, a
Principled BSDF (Random Walk (Skin)) for Cycles and glTF, and AOV outputs for compositing.

The group's inputs are the skin's **live controls**: changing one changes a value, not the
tree, so EEVEE does not recompile and a file opened without the extension renders the same.
They are:
  Scatter Scale     the profile's width k (1 = the profile as measured).  The LUT is a function of
                    r / sigma, so widening the profile by k is exactly looking the LUT up at k x the
                    curvature; the penumbra LUT at width / k; Cycles' radius x k.  The baked softened
                    normals were blurred at the bake's width: re-bake after a large change.
  Curvature         1/mm, used when no baked curvature is linked.
  Red/Green/Blue Softening   blend of the detailed towards the smooth normal per channel
                    (without baked softened normals).
  Penumbra Width    mm, the shadow-edge scattering's penumbra.
  Specular Intensity, Specular Roughness   both speculars (the roughness drives the physical lobes
                    and Cycles; the paper's Blinn-Phong keeps its exponent, 40 or the shininess map).
  Ambient Color / Ambient Amount   the paper's lerp(diffuse, ambient, lerpAmount).
  Wrap, Scatter Width, Scatter Color   Algorithm 1 (the level-of-detail look).

What the group renders (``skin_shading.core.shading.skin_material`` is its numpy twin):

    diffuse  = lerp(S + sum_i f_i R_i (V'_i D_i - V_i saturate(N_s.L_i) + T(d / k) E_i), ambient, amount) x albedo
    specular = sum_i g_i R_i V_i spec_i [+ world specular] (the paper's Blinn-Phong, or the physical lobes)

over the scattered lights i (f, g: the light's diffuse and specular factors); every light EEVEE
renders enters the visibility V (``_visibility``), scattered or not (``lights`` entries with
``scatter`` False get a Skin Light group and drivers, no shading).
    EEVEE    = Emission(max(diffuse + specular, 0))        (+ two GGX BSDF lobes with ``bsdf_specular``)

The physical specular (``specular`` PHYSICAL) is either computed here (``_physical_specular`` per
scattered light, widened by the light's angular radius, ``_world_specular`` for a uniform world) or,
with ``bsdf_specular`` (the plan's, when the scene needs it), two Principled BSDF lobes that EEVEE lights.

S is EEVEE's own diffuse lighting of a white surface with the Lambert normal (Shader to RGB), used
only when the plan needs shadows or world light; see node_groups/skin_light_mix.py.  T(d / k) E_i is
the light through thin parts (node_groups/skin_transmission.py: the profile's transmittance at the
baked thickness d over Scatter Scale k, times the far side's irradiance), only when the plan
simulates transmission; the group then has a Thickness Code input (exp(-d / 4 mm)), fed from the thickness map.

``params``: ``lights`` [{name, type, shadowed, scatter}], ``shading`` (PRE_INTEGRATED or WRAP),
``normals`` (baked, blend or single), ``eevee_lambert``, ``shadows``, ``shadow_scatter``, ``transmission``,
``specular`` (PAPER or PHYSICAL), ``bsdf_specular``, ``world_specular`` ({"node": the world's Background
node} or None; bound ``@world``), ``radius_units`` (the profile's mean scattering distance per
channel in Blender units), ``lut_rows`` ({height, min_radius_mm} of the LUT, for the rows the shading group
takes as inputs), ``interfaces`` (the sub-groups' outputs, by key); bound data-blocks:
``@shading``, ``@light_<TYPE>``, ``@mix``, ``@mix_shadowed``, ``@transmission``, ``@light:<name>`` and
``@light_data:<name>``.
"""

import math

NAME = "Skin Material"
VERSION = 5
DESCRIPTION = "The skin material's shading: every light, EEVEE's shadows and world, scattering and specular"

#: Skin's reflectance at normal incidence (IOR 1.4).
SKIN_F0 = ((1.4 - 1.0) / (1.4 + 1.0)) ** 2
#: Unreal's dual-lobe skin specular: roughness x 0.75 and x 1.3, 85 % of the energy in the first.  The
#: Lobe Split control blends from one lobe at the roughness (0) to these (1).
LOBES = ((0.75, 0.85), (1.3, 0.15))
#: The paper's specular colour (Algorithm 2).
PAPER_SPECULAR = (0.094, 0.114, 0.173)
#: Per light type, the constant that turns colour x power into the radiance a white Lambertian
#: surface facing the light reflects (measured against EEVEE, see node_groups/skin_light.py).
RADIANCE_CONSTANT = {"SUN": 1.0 / math.pi, "POINT": 1.0 / (4.0 * math.pi**2), "SPOT": 1.0 / (4.0 * math.pi**2),
                     "AREA": 1.0 / math.pi**2}
DEFAULT_ALBEDO = (0.80, 0.56, 0.47, 1.0)

#: Cycles' Random Walk (Skin) gets the albedo clamped to this (per channel): above ~0.915 Cycles' albedo fit
#: saturates (w = 0.999999), the walks outlive its 256-flight cap and Skin's radius remap collapses (at 1.0
#: the red mean free path is 0.0017 x Radius: light no longer travels).  docs/cycles.md.
CYCLES_MAX_BASE_COLOR = 0.9
#: The Radius factor 1 / m(b) at the clamped base colour b, as (b, factor) knots, linear in between: m is
#: the walk's mean exit distance per unit Radius (Skin, Subsurface IOR 1.4, anisotropy 0), so that Radius x
#: factor has the walk's light leave as far from its entry, on average, as the profile's (the definition of
#: ``Profile.mean_distance_mm``).  From ``python -m evaluation.cycles_calibration --radius-knots`` (the
#: numpy model of Cycles' kernel, ``cycles_calibration.radius_knots``): every 0.05 below 0.7, then both ends
#: of each step of Skin's remap (its 12-step bisection quantises the mean free path: 0.0469 -> 0.0271 x
#: Radius at b = 0.8885), 1e-4 apart.  Against the model (the quantised remap x the fitted exit distance,
#: whose fit is within 0.3 % RMS of its Monte Carlo values): < 0.6 % below b = 0.5, < 3.5 % from 0.5 to
#: 0.7 (the remap's steps smoothed), < 0.15 % above 0.7 except inside the ten 1e-4-wide ramps.  Valid for
#: any albedo (clamped to [0, 0.9] first) and, the factor not depending on it, any Scatter Scale > 0.
CYCLES_RADIUS_KNOTS = (
    (0.0, 1.05608), (0.05, 1.16742), (0.1, 1.29569), (0.15, 1.43799),
    (0.2, 1.591), (0.25, 1.75367), (0.3, 1.92672), (0.35, 2.11252),
    (0.4, 2.31476), (0.45, 2.53762), (0.5, 2.7852), (0.55, 3.06184),
    (0.6, 3.37403), (0.65, 3.73474), (0.7, 4.10201), (0.701681, 4.0882),
    (0.701781, 4.29712), (0.713566, 4.19584), (0.713666, 4.43489), (0.726465, 4.31978),
    (0.726565, 4.5978), (0.740587, 4.46531), (0.740687, 4.79551), (0.756222, 4.64054),
    (0.756322, 5.04372), (0.773789, 4.85862), (0.773889, 5.37025), (0.793934, 5.14265),
    (0.794034, 5.82995), (0.817752, 5.53775), (0.817852, 6.55093), (0.847387, 6.14763),
    (0.847487, 7.93486), (0.888407, 7.28793), (0.888507, 12.62053), (0.9, 12.33563),
)

#: The live controls: (name, kind, default, min, max, description).  Shared with the panel.
CONTROLS = (
    ("Scatter Scale", "FLOAT", 1.0, 0.05, 20.0,
     "Width of the skin's diffusion profile: above 1 softer (light travels farther), below 1 harder"),
    ("Curvature", "FLOAT", 0.1, 0.0, 1.0e6,
     "Curvature 1/r in 1/mm where no baked curvature is linked (0.1 is a 10 mm radius, 0 is flat)"),
    ("Red Softening", "FLOAT", 1.0, 0.0, 1.0,
     "Red's blend from the detailed (0) to the smooth (1) normal, without baked softened normals"),
    ("Green Softening", "FLOAT", 0.22, 0.0, 1.0, "Green's blend from the detailed to the smooth normal"),
    ("Blue Softening", "FLOAT", 0.14, 0.0, 1.0, "Blue's blend from the detailed to the smooth normal"),
    ("Penumbra Width", "FLOAT", 20.0, 0.001, 10000.0,
     "Width of shadow edges on the skin, mm: light scatters across them (FaceWorks uses 8-100)"),
    ("Specular Intensity", "FLOAT", 1.0, 0.0, 10.0,
     "Strength of the specular (1 is skin's F0 of 0.028, or the paper's specular colour)"),
    ("Specular Roughness", "FLOAT", 0.45, 0.0, 1.0,
     "Roughness of the physical specular and of Cycles' (the paper's Blinn-Phong keeps exponent 40)"),
    ("Lobe Split", "FLOAT", 0.0, 0.0, 1.0,
     "Physical specular: 0 is one GGX lobe at the roughness (as Cycles' Principled BSDF), 1 is Unreal's "
     "skin (lobes at 0.75 and 1.3 x the roughness, mixed 85/15)"),
    ("Ambient Color", "COLOR", (0.05, 0.05, 0.05, 1.0), None, None, "The paper's ambient colour"),
    ("Ambient Amount", "FLOAT", 0.0, 0.0, 1.0, "The paper's lerpAmount: blend of the lit diffuse towards the ambient"),
    ("Wrap", "FLOAT", 0.5, 0.0, 1.0, "Wrap lighting (level of detail): how far light wraps past the terminator"),
    ("Scatter Width", "FLOAT", 0.3, 0.0, 1.0, "Wrap lighting: width of the reddish band at the terminator"),
    ("Scatter Color", "COLOR", (0.15, 0.0, 0.0, 1.0), None, None, "Wrap lighting: colour of the terminator band"),
)


def _inputs(g):
    """The group's inputs: the textures the material feeds in, then the live controls."""
    sockets = {
        "albedo": g.input("Albedo", "COLOR", DEFAULT_ALBEDO, description="Skin colour (the albedo texture)"),
        "normal": g.input("Normal", "VECTOR", (0.0, 0.0, 0.0), hide_value=True,
                          description="Detailed normal (a Normal Map node); unlinked: the smooth normal"),
    }
    for channel in ("Red", "Green", "Blue"):
        sockets[channel] = g.input(f"{channel} Normal", "VECTOR", (0.0, 0.0, 0.0), hide_value=True,
                                   description=f"The {channel.lower()}-softened normal map (baked); unlinked: the detailed normal")
    sockets["shininess_map"] = g.input(
        "Shininess Map", "FLOAT", 1.0 / 128.0, min=0.0, max=1.0,
        description="The paper's specular map alpha: exponent 40 x 128 x alpha (1/128 gives 40)")
    sockets["specular_map"] = g.input("Specular Map", "FLOAT", 1.0, min=0.0, max=1.0,
                                      description="Specular intensity map (1: the full intensity)")
    for name, kind, default, low, high, description in CONTROLS:
        sockets[name] = g.input(name, kind, default, min=low, max=high, description=description)
    return sockets


def _normal_or(g, vector, fallback, label):
    """``vector`` where it is linked (non-zero), else ``fallback``: unlinked group inputs read (0, 0, 0)."""
    linked = g.greater_than(g.vmath("LENGTH", vector, label=f"|{label}|"), 0.5, label=f"{label} Linked")
    return g.mix(linked, fallback, vector, label=label)


def _light_drivers(g, node, light):
    """Drivers of a Skin Light group node from its light (AVERAGE drivers and simple expressions)."""
    name, kind = light["name"], light["type"]
    k = RADIANCE_CONSTANT[kind]
    obj, data = f"@light:{name}", f"@light_data:{name}"
    for i in range(3):
        g.driver(node, "Light Color", i, f"color * energy * {k!r} * (1 - hide)",
                 [("color", "LIGHT", data, f"color[{i}]"), ("energy", "LIGHT", data, "energy"),
                  ("hide", "OBJECT", obj, "hide_render")])
        if kind != "POINT":
            g.driver(node, "Light Axis", i, None, [("axis", "OBJECT", obj, f"matrix_world[2][{i}]")])
        if kind != "SUN":
            g.driver(node, "Light Location", i, None, [("location", "OBJECT", obj, f"matrix_world[3][{i}]")])
    if kind == "SUN":
        g.driver(node, "Sun Angle", None, None, [("angle", "LIGHT", data, "angle")])
    elif kind in ("POINT", "SPOT"):
        g.driver(node, "Light Radius", None, None, [("radius", "LIGHT", data, "shadow_soft_size")])
    if kind == "SPOT":
        g.driver(node, "Spot Cos Half Angle", None, "cos(size / 2)", [("size", "LIGHT", data, "spot_size")])
        g.driver(node, "Spot Blend Width", None, "(1 - cos(size / 2)) * blend",
                 [("size", "LIGHT", data, "spot_size"), ("blend", "LIGHT", data, "spot_blend")])


def _light_factors(g, light):
    """The light's Diffuse and Specular factors (Light > Influence), driven: (diffuse, specular) sockets."""
    data = f"@light_data:{light['name']}"
    out = []
    for label, prop in (("Diffuse", "diffuse_factor"), ("Specular", "specular_factor")):
        factor = g.math("MULTIPLY", 1.0, 1.0, label=f"{label} Factor {light['name']}")
        g.driver(factor.node, "Value", None, None, [("factor", "LIGHT", data, prop)])
        out.append(factor)
    return tuple(out)


def build(g, params):
    inputs = _inputs(g)
    interfaces = params["interfaces"]
    pre_integrated = params["shading"] == "PRE_INTEGRATED"
    normals = params.get("normals", "single") if pre_integrated else "wrap"
    # The level-of-detail look (wrap lighting) keeps its own analytic specular: a BSDF lobe would cost it
    # most of what it saves.
    physical = params.get("specular", "PAPER") == "PHYSICAL" and pre_integrated
    # The physical lobes as EEVEE BSDFs (world reflections of any world; rendered Dithered), or computed
    # here (GGX per scattered light, a uniform world's reflection: no closure, rendered Blended).
    lobes_in_eevee = physical and params.get("bsdf_specular", True)
    lobes_in_nodes = physical and not lobes_in_eevee
    eevee_lambert = bool(params.get("eevee_lambert")) or bool(params.get("shadows"))
    thickness = None
    if params.get("transmission"):  # an input only then: without it the interface is as before
        thickness = g.input("Thickness Code", "FLOAT", 0.0, min=0.0, max=1.0,
                            description="The baked thickness map's code exp(-d / 4 mm), filtered (0: nothing "
                                        "crosses): light through thin parts (Skin Transmission)")

    geometry = g.node("ShaderNodeNewGeometry", "Geometry")
    position = g.socket(geometry, "Position", "VECTOR")
    smooth = g.socket(geometry, "Normal", "VECTOR")
    view = g.socket(geometry, "Incoming", "VECTOR")
    detailed = _normal_or(g, inputs["normal"], smooth, "Detailed Normal")
    scale = g.maximum(inputs["Scatter Scale"], 1e-3, label="Scale > 0")
    curvature = g.math("MULTIPLY", inputs["Curvature"], scale, label="Curvature x Scale")
    penumbra = g.math("DIVIDE", inputs["Penumbra Width"], scale, label="Penumbra / Scale")
    intensity = g.math("MULTIPLY", inputs["Specular Intensity"], inputs["specular_map"], label="Specular Level")
    lobe_roughness = _lobe_roughness(g, inputs) if lobes_in_nodes else None
    view_terms = _view_terms(g, detailed, view, lobe_roughness) if lobes_in_nodes else None
    paper_specular = (0.0, 0.0, 0.0) if physical else g.vmath(
        "SCALE", PAPER_SPECULAR, scale=intensity, label="Specular Color")

    # The per-light groups (their ``material_instance`` variants) take unit vectors: each is normalised here
    # once, not once a light (EEVEE's compiler does not merge the repeats).
    unit_smooth = g.normalize(smooth, label="Smooth Normal Unit")
    channel = {}
    if normals == "baked":
        for name in ("Red", "Green", "Blue"):
            channel[name] = g.normalize(_normal_or(g, inputs[name], detailed, f"{name} Normal"),
                                        label=f"{name} Normal Unit")
        lambert_normal = channel["Green"]
    elif normals == "blend":
        lambert_normal = g.normalize(g.mix(inputs["Green Softening"], detailed, smooth, label="Lambert Blend"),
                                     label="Lambert Normal")
    else:
        lambert_normal = unit_smooth
    unit_detailed = g.normalize(detailed, label="Detailed Normal Unit") if pre_integrated else None
    unit_view = g.normalize(view, label="View Unit") if pre_integrated else None
    # The LUT's rows (curvature only) once for every light, where the shading group takes them.
    shading_inputs = {i["name"] for i in interfaces["shading"].interface if i["in_out"] == "INPUT"}
    lut_rows = None
    if pre_integrated and "LUT Row v0" in shading_inputs:
        rows = params["lut_rows"]
        lut_rows = dict(zip(("LUT Row v0", "LUT Row v1", "LUT Row Weight"),
                            g.lut_rows(curvature, rows["height"], rows["min_radius_mm"])))

    per_light, lambert_only = [], []
    for light in params["lights"]:
        name = light["name"]
        light_node = g.group(f"Light {name}", f"light_{light['type']}", interfaces[f"light_{light['type']}"],
                             {"Position": position})
        _light_drivers(g, light_node["_node"], light)
        factors = _light_factors(g, light)
        if not light.get("scatter", True):  # lit by EEVEE's Lambert only: it enters the visibility
            lambert_only.append((light, light_node, None, factors))
            continue
        direction = light_node["Direction"]
        shade_inputs = {"Normal": detailed, "Light Direction": direction, "View Direction": view}
        if pre_integrated:  # the material_instance variant: unit vectors, the LUT's rows
            shade_inputs.update({"Normal": unit_detailed, "View Direction": unit_view, "Curvature": curvature,
                                 "Specular Alpha": inputs["shininess_map"], "Specular Color": paper_specular,
                                 **(lut_rows or {})})
            if normals == "baked":
                shade_inputs.update({f"{c} Normal": channel[c] for c in ("Red", "Green", "Blue")})
            elif normals == "blend":
                shade_inputs["Smooth Normal"] = unit_smooth
                shade_inputs.update({f"{c} Softening": inputs[f"{c} Softening"] for c in ("Red", "Green", "Blue")})
        else:
            shade_inputs.update({"Wrap": inputs["Wrap"], "Scatter Width": inputs["Scatter Width"],
                                 "Scatter Color": inputs["Scatter Color"], "Specular Color": paper_specular})
        shading = g.group(f"Shading {name}", "shading", interfaces["shading"], shade_inputs)
        per_light.append((light, light_node, shading, factors))

    lit = None
    if eevee_lambert:
        diffuse_bsdf = g.node("ShaderNodeBsdfDiffuse", "EEVEE Diffuse", inputs={"Color": (1.0, 1.0, 1.0, 1.0)})
        g.link(lambert_normal, diffuse_bsdf, "Normal")
        to_rgb = g.node("ShaderNodeShaderToRGB", "EEVEE Lighting")
        g.link(g.socket(diffuse_bsdf, "BSDF", "SHADER"), to_rgb, "Shader")
        lit = g.socket(to_rgb, "Color", "COLOR")
    # saturate(N_s.L) once a light: the visibility estimate and the light's mix both use it.
    lambert_cosine = {}
    if eevee_lambert:
        for light, light_node, _, _ in per_light + lambert_only:
            lambert_cosine[light["name"]] = g.maximum(
                g.dot(lambert_normal, light_node["Direction"], label=f"N_s.L {light['name']}"), 0.0,
                label=f"N_s.L+ {light['name']}")
    visibility = None
    if params.get("shadows") and per_light:
        visibility = _visibility(g, lit, per_light + lambert_only, lambert_cosine)

    scatter, specular = [], []
    for light, light_node, shading, (diffuse_factor, specular_factor) in per_light:
        shadowed = bool(params.get("shadows")) and light.get("shadowed", True)
        light_specular = shading["Specular" if pre_integrated else "Specular Color"]
        if lobes_in_nodes:
            light_specular = _physical_specular(g, lobe_roughness, view_terms, detailed, view, light_node["Direction"],
                                                intensity, light_node.get("Angular Radius"), light["name"])
        # (the groups' material_instance variant: the light's factors go in, its outputs come out scaled)
        mix_inputs = {"Diffuse": shading["Diffuse" if pre_integrated else "Diffuse Color"],
                      "Specular": light_specular,
                      "Radiance": light_node["Radiance"], "Light Direction": light_node["Direction"],
                      "Diffuse Factor": diffuse_factor, "Specular Factor": specular_factor}
        if eevee_lambert:
            mix_inputs["Lambert"] = lambert_cosine[light["name"]]
        if shadowed:
            mix_inputs.update({"Geometry Normal": unit_smooth, "Visibility": visibility})
            if params.get("shadow_scatter"):
                mix_inputs["Penumbra Width"] = penumbra
        key = "mix_shadowed" if shadowed else "mix"
        mix = g.group(f"Mix {light['name']}", key, interfaces[key], mix_inputs)
        # EEVEE scales the light's diffuse and specular by its factors (S included): the mix's outputs are.
        scatter.append(mix["Scatter"])
        if thickness is not None:  # light through thin parts: no shadow (see node_groups/skin_transmission.py)
            through = g.group(f"Transmission {light['name']}", "transmission", interfaces["transmission"],
                              {"Thickness Code": thickness, "Albedo": inputs["albedo"], "Scatter Scale": scale,
                               "Normal": smooth, "Light Direction": light_node["Direction"],
                               "Radiance": light_node["Radiance"]})
            scatter.append(g.vmath("SCALE", through["Transmission"], scale=diffuse_factor,
                                   label=f"Transmission x Factor {light['name']}"))
        specular.append(mix["Specular"])

    diffuse_light = _total(g, scatter, "Scatter Sum")
    if lit is not None:
        diffuse_light = g.vmath("ADD", lit, diffuse_light, label="Diffuse Light")
    diffuse_light = g.mix(inputs["Ambient Amount"], diffuse_light, inputs["Ambient Color"], kind="COLOR",
                          label="Ambient Blend")
    diffuse = g.vmath("MULTIPLY", diffuse_light, inputs["albedo"], label="Albedo x Light")
    if physical:
        # The lobes reflect F(N.V) of the light, which the diffuse then lacks: Schlick at skin's F0,
        # scaled by the intensity (0 reflects nothing, as the Principled BSDF at IOR Level 0).
        cosine = g.saturate(g.dot(detailed, view, label="N.V"), label="N.V+")
        schlick = g.multiply_add(g.power(1.0 - cosine, 5.0, label="(1 - N.V)^5"), 1.0 - SKIN_F0, SKIN_F0,
                                 label="Schlick")
        fresnel = g.math("MULTIPLY", schlick, intensity, clamp=True, label="Fresnel")
        diffuse = g.vmath("SCALE", diffuse, scale=1.0 - fresnel, label="Diffuse x (1 - F)")
    if lobes_in_nodes and params.get("world_specular"):
        specular.append(_world_specular(g, lobe_roughness, detailed, view, intensity, params["world_specular"]))
    analytic = _total(g, specular, "Specular Sum") if not lobes_in_eevee else None
    final = g.vmath("ADD", diffuse, analytic, label="Final") if analytic is not None else diffuse
    final = g.vmath("MAXIMUM", final, (0.0, 0.0, 0.0), label="Final >= 0")
    emission = g.node("ShaderNodeEmission", "Emission", inputs={"Strength": 1.0})
    g.link(final, emission, "Color")
    shader = g.socket(emission, "Emission", "SHADER")
    if lobes_in_eevee:
        shader = _add(g, shader, _specular_lobes(g, inputs, detailed, intensity), "Emission + Specular")
    g.output("EEVEE", "SHADER", shader, description="The skin for EEVEE (plug into a Material Output for EEVEE)")
    g.output("Diffuse", "COLOR", diffuse, description="The skin's diffuse: albedo x light, scattering included (AOV)")
    g.output("Specular", "COLOR", analytic if analytic is not None else g.combine_color(0.0, 0.0, 0.0, label="No Analytic Specular"),
             description="The specular the material computes (AOV); EEVEE's BSDF lobes go to its glossy passes")
    # Cycles' walk: the albedo clamped, the radius mapped at the clamped colour (docs/cycles.md).
    cycles_base = _cycles_base_color(g, inputs["albedo"])
    radius = g.combine_xyz(*params["radius_units"], label="Profile Radius")
    radius = g.vmath("SCALE", radius, scale=scale, label="Radius x Scale")
    g.output("Cycles Base Color", "COLOR", cycles_base,
             description=f"The albedo clamped to [0, {CYCLES_MAX_BASE_COLOR:g}] per channel (for Cycles' Random Walk (Skin))")
    g.output("Subsurface Radius", "VECTOR",
             g.vmath("MULTIPLY", radius, _cycles_radius_factor(g, cycles_base), label="Mapped Radius"),
             description="The profile's mean scattering distance x Scatter Scale x the walk's radius factor at the "
                         "Cycles Base Color, Blender units (for Cycles)")
    g.output("Roughness", "FLOAT", inputs["Specular Roughness"], description="Specular Roughness (for Cycles)")
    g.output("Specular IOR Level", "FLOAT", g.math("MULTIPLY", intensity, 0.5, label="IOR Level"),
             description="0.5 x the specular intensity: skin's F0 at intensity 1 (for Cycles)")


def cycles_radius_factor(base):
    """The Radius factor at clamped base colour ``base`` (one channel), as the node chain computes it:
    CYCLES_RADIUS_KNOTS interpolated linearly, held flat outside them."""
    base = min(max(float(base), 0.0), CYCLES_MAX_BASE_COLOR)
    for (b0, f0), (b1, f1) in zip(CYCLES_RADIUS_KNOTS[:-1], CYCLES_RADIUS_KNOTS[1:]):
        if base <= b1:
            return f0 + (f1 - f0) * max(base - b0, 0.0) / (b1 - b0)
    return CYCLES_RADIUS_KNOTS[-1][1]


def _cycles_base_color(g, albedo):
    """min(max(albedo, 0), CYCLES_MAX_BASE_COLOR) per channel: a texture or a user's node may go outside [0, 1]."""
    low = g.vmath("MAXIMUM", albedo, (0.0, 0.0, 0.0), label="Albedo >= 0")
    return g.vmath("MINIMUM", low, (CYCLES_MAX_BASE_COLOR,) * 3, label="Cycles Base Color")


def _cycles_radius_factor(g, base):
    """``cycles_radius_factor`` per channel of ``base`` (a vector in [0, 0.9]): the first knot's factor plus,
    per segment, its rise times the clamped fraction of the segment below ``base`` (a clamped vector Map Range
    each, so no large slopes cancel in float32: a step's 1e-4-wide ramp rises by up to 5.3)."""
    total = None
    for index, ((b0, f0), (b1, f1)) in enumerate(zip(CYCLES_RADIUS_KNOTS[:-1], CYCLES_RADIUS_KNOTS[1:])):
        rise = g.node("ShaderNodeMapRange", f"Radius Factor Segment {index}",
                      {"data_type": "FLOAT_VECTOR", "clamp": True},
                      {"Vector": base, "From_Min_FLOAT3": (b0,) * 3, "From_Max_FLOAT3": (b1,) * 3,
                       "To_Min_FLOAT3": (0.0,) * 3, "To_Max_FLOAT3": (f1 - f0,) * 3})
        rise = g.socket(rise, "Vector", "VECTOR")
        first = (CYCLES_RADIUS_KNOTS[0][1],) * 3
        total = g.vmath("ADD", first if total is None else total, rise, label=f"Radius Factor {index}")
    return total


def _total(g, sockets, label):
    result = None
    for index, socket in enumerate(sockets):
        result = socket if result is None else g.vmath("ADD", result, socket, label=f"{label} {index}")
    return result if result is not None else g.combine_xyz(0.0, 0.0, 0.0, label=f"{label} (no light)")


def _add(g, a, b, label):
    node = g.node("ShaderNodeAddShader", label)
    g.link(a, node, "Shader")
    g.link(b, node, "Shader_001")
    return g.socket(node, "Shader", "SHADER")


def _lobe_roughness(g, inputs):
    """The two lobes' roughness at Lobe Split t, roughness x (1 + (k - 1) t) capped at 1, and the second
    lobe's weight 0.15 t (``core.shading.lobe_roughnesses``)."""
    split = inputs["Lobe Split"]
    roughness = []
    for scale, _ in LOBES:
        factor = g.multiply_add(split, scale - 1.0, 1.0, label=f"Lobe Scale {scale:g}")
        roughness.append(g.math("MINIMUM", g.math("MULTIPLY", inputs["Specular Roughness"], factor,
                                                  label=f"Roughness x {scale:g}"), 1.0, label=f"Roughness {scale:g} <= 1"))
    return roughness, g.math("MULTIPLY", split, LOBES[1][1], label="Second Lobe Weight")


def _view_terms(g, normal, view, lobe_roughness):
    """What every light's physical specular shares: 2 N.V (N.V clamped above 0), N.V^2 and each lobe's
    roughness^2 (its alpha before the light widens it)."""
    n_v = g.maximum(g.dot(normal, view, label="N.V Specular"), 1e-4, label="N.V+ Specular")
    alphas = [g.math("MULTIPLY", r, r, label=f"alpha {scale:g}") for (scale, _), r in zip(LOBES, lobe_roughness[0])]
    return (g.math("MULTIPLY", n_v, 2.0, label="2 N.V Specular"), g.math("MULTIPLY", n_v, n_v, label="N.V^2 Specular"),
            alphas)


def _physical_specular(g, lobe_roughness, view_terms, normal, view, light, intensity, angular_radius, name):
    """One light's physical specular per unit radiance (``core.shading.physical_specular``): per lobe
    pi D Vis saturate(N.L) = a2 Vis N.L / (N.H^2 (a2 - 1) + 1)^2 (GGX, alpha widened by half the light's
    angular radius, Smith's height-correlated Vis = 0.5 / (N.L Lv + N.V Ll), computed as
    a2 N.L / ((2 N.L Lv + 2 N.V Ll) den^2)), the lobes mixed, times intensity x Schlick(V.H).  The sum is
    positive (N.V >= 1e-4, Ll >= alpha >= 1e-3) and Math Divide gives 0 for 0/0 besides.  ``view_terms``
    holds what every light shares (``_view_terms``)."""
    half = g.normalize(g.vmath("ADD", view, light, label=f"V + L {name}"), label=f"H {name}")
    n_l = g.saturate(g.dot(normal, light, label=f"N.L {name}"), label=f"N.L+ {name}")
    two_n_v, n_v2, base_alphas = view_terms  # the same for every light: computed once
    two_n_l = g.math("MULTIPLY", n_l, 2.0, label=f"2 N.L {name}")
    n_h = g.saturate(g.dot(normal, half, label=f"N.H {name}"), label=f"N.H+ {name}")
    n_h2 = g.math("MULTIPLY", n_h, n_h, label=f"N.H^2 {name}")
    n_l2 = g.math("MULTIPLY", n_l, n_l, label=f"N.L^2 {name}")
    weight = lobe_roughness[1]
    lobes = []
    for (scale, _), alpha in zip(LOBES, base_alphas):
        tag = f"{scale:g} {name}"
        if angular_radius is not None:
            alpha = g.multiply_add(angular_radius, 0.5, alpha, label=f"alpha widened {tag}")
        alpha = g.math("MINIMUM", g.maximum(alpha, 1e-3, label=f"alpha > 0 {tag}"), 1.0, label=f"alpha <= 1 {tag}")
        a2 = g.math("MULTIPLY", alpha, alpha, label=f"a2 {tag}")
        one_minus = g.math("SUBTRACT", 1.0, a2, label=f"1 - a2 {tag}")
        denominator = g.multiply_add(n_h2, g.math("SUBTRACT", a2, 1.0, label=f"a2 - 1 {tag}"), 1.0, label=f"D denominator {tag}")
        lambda_v = g.math("MULTIPLY", two_n_l, g.math("SQRT", g.multiply_add(n_v2, one_minus, a2, label=f"Lv^2 {tag}"),
                                                      label=f"Lv {tag}"), label=f"2 N.L Lv {tag}")
        lambda_l = g.math("MULTIPLY", two_n_v, g.math("SQRT", g.multiply_add(n_l2, one_minus, a2, label=f"Ll^2 {tag}"),
                                                      label=f"Ll {tag}"), label=f"2 N.V Ll {tag}")
        vis_denominator = g.math("MULTIPLY", g.math("ADD", lambda_v, lambda_l, label=f"Vis sum {tag}"),
                                 g.math("MULTIPLY", denominator, denominator, label=f"D den^2 {tag}"), label=f"Lobe den {tag}")
        lobes.append(g.math("DIVIDE", g.math("MULTIPLY", a2, n_l, label=f"a2 N.L {tag}"), vis_denominator,
                            label=f"Lobe {tag}"))
    mixed = g.mix(weight, lobes[0], lobes[1], kind="FLOAT", label=f"Lobes {name}")
    v_h = g.saturate(g.dot(view, half, label=f"V.H {name}"), label=f"V.H+ {name}")
    schlick = g.multiply_add(g.power(1.0 - v_h, 5.0, label=f"(1 - V.H)^5 {name}"), 1.0 - SKIN_F0, SKIN_F0,
                             label=f"Schlick {name}")
    fresnel = g.math("MULTIPLY", schlick, intensity, clamp=True, label=f"Fresnel {name}")
    return g.math("MULTIPLY", mixed, fresnel, label=f"Physical Specular {name}")


def _world_specular(g, lobe_roughness, normal, view, intensity, world):
    """A uniform world's reflection in the two lobes (``core.shading.world_specular``): the world's colour
    x strength (driven from its Background node ``world["node"]``) x intensity x min(F0 A + B, 1), A and B from
    Karis's fit of the split sum."""
    path = f'node_tree.nodes["{world["node"]}"].inputs'
    colour = g.combine_xyz(0.0, 0.0, 0.0, label="World Colour")
    for index, axis in enumerate("XYZ"):
        g.driver(colour.node, axis, None, "colour * strength",
                 [("colour", "WORLD", "@world", f"{path}[0].default_value[{index}]"),
                  ("strength", "WORLD", "@world", f"{path}[1].default_value")])
    n_v = g.saturate(g.dot(normal, view, label="World N.V"), label="World N.V+")
    roughness, weight = lobe_roughness
    albedo = []
    for (scale, _), r in zip(LOBES, roughness):
        tag = f"{scale:g}"
        r0 = g.math("SUBTRACT", 1.0, r, label=f"EnvBRDF r0 {tag}")
        r1 = g.multiply_add(r, -0.0275, 0.0425, label=f"EnvBRDF r1 {tag}")
        r2 = g.multiply_add(r, -0.572, 1.04, label=f"EnvBRDF r2 {tag}")
        r3 = g.multiply_add(r, 0.022, -0.04, label=f"EnvBRDF r3 {tag}")
        falloff = g.math("EXPONENT", g.math("MULTIPLY", n_v, -9.28 * math.log(2.0), label=f"-9.28 N.V ln2 {tag}"),
                         label=f"2^(-9.28 N.V) {tag}")
        a004 = g.multiply_add(g.math("MINIMUM", g.math("MULTIPLY", r0, r0, label=f"r0^2 {tag}"), falloff,
                                     label=f"min {tag}"), r0, r1, label=f"a004 {tag}")
        scale_a = g.multiply_add(a004, -1.04, r2, label=f"EnvBRDF A {tag}")
        bias_b = g.multiply_add(a004, 1.04, r3, label=f"EnvBRDF B {tag}")
        albedo.append(g.math("MINIMUM", g.multiply_add(scale_a, SKIN_F0, bias_b, label=f"F0 A + B {tag}"), 1.0,
                             label=f"F0 A + B <= 1 {tag}"))  # the fit passes 1 at grazing for a mirror
    mixed = g.mix(weight, albedo[0], albedo[1], kind="FLOAT", label="World Lobes")
    return g.vmath("SCALE", colour, scale=g.math("MULTIPLY", mixed, intensity, label="World Lobes x Intensity"),
                   label="World Specular")


def _specular_lobes(g, inputs, normal, intensity):
    """Two GGX lobes with skin's Fresnel (IOR 1.4), as black Principled BSDFs: EEVEE lights them with its
    shadows and world reflections.  Lobe Split t: roughness x (1 + (k - 1) t) for Unreal's k = 0.75 and
    1.3, the second lobe weighted 0.15 t (t = 0: one lobe, Cycles' Principled specular)."""
    roughness_of, weight = _lobe_roughness(g, inputs)
    lobes = []
    for (scale, _), roughness in zip(LOBES, roughness_of):
        bsdf = g.node("ShaderNodeBsdfPrincipled", f"Specular Lobe {scale:g}",
                      inputs={"Base Color": (0.0, 0.0, 0.0, 1.0), "IOR": 1.4, "Subsurface Weight": 0.0},
                      by_name=True)
        g.link(roughness, bsdf, "Roughness")
        g.link(normal, bsdf, "Normal")
        g.link(g.math("MULTIPLY", intensity, 0.5, label=f"IOR Level {scale:g}"), bsdf, "Specular IOR Level")
        lobes.append(g.socket(bsdf, "BSDF", "SHADER"))
    mix = g.node("ShaderNodeMixShader", "Specular Lobes")
    g.link(weight, mix, "Fac")
    g.link(lobes[0], mix, "Shader")
    g.link(lobes[1], mix, "Shader_001")
    return g.socket(mix, "Shader", "SHADER")


def _visibility(g, lit, lights, lambert_cosine):
    """EEVEE's shadowing at the point, V in [0, 1]: its Lambert lighting S (every light it renders, the
    world) less what the lights that cast no shadow give, over what the shadowed lights would give
    unshadowed: (S - sum_u f_u R_u N_s.L_u+) / sum_s f_s R_s N_s.L_s+ (f the light's diffuse factor).
    ``lights`` holds every light EEVEE renders, scattered or not, so S and the sums describe the same
    set.  One estimate serves every shadowed light (EEVEE gives no light's own); world light makes it
    read high.  Math Divide gives 0 for 0/0, and the mix groups ignore shadows near the terminator,
    where the ratio is ill-conditioned.  ``lambert_cosine``: saturate(N_s.L) of each light, by name."""
    third = (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0)
    measured = g.dot(lit, third, label="Lambert Mean")
    sums = {True: None, False: None}
    for light, light_node, _, (diffuse_factor, _) in lights:
        name = light["name"]
        mean = g.dot(light_node["Radiance"], third, label=f"Radiance Mean {name}")
        cosine = lambert_cosine[name]
        term = g.math("MULTIPLY", g.math("MULTIPLY", mean, diffuse_factor, label=f"Radiance x Factor {name}"),
                      cosine, label=f"Unshadowed {name}")
        key = bool(light.get("shadowed", True))
        sums[key] = term if sums[key] is None else g.math("ADD", sums[key], term, label=f"Unshadowed Sum {name}")
    if sums[False] is not None:
        measured = g.math("SUBTRACT", measured, sums[False], label="Shadowed Lights' Lambert")
    if sums[True] is None:
        return g.math("ADD", 1.0, 0.0, label="Visibility")  # no shadowed light: nothing is shadowed
    return g.math("DIVIDE", measured, sums[True], clamp=True, label="Visibility")


# -- the material's top-level tree -------------------------------------------------------------------

def build_tree_name(params):
    return "Skin Material Tree"


#: The names the add-on gives the nodes around the group (the user's textures keep theirs).
GROUP_NODE = "Skin Material"


def build_tree(g, params):
    """The material's tree.  Nodes marked ``seeded`` (the textures taken over from the original
    material) are made once and then belong to the user; the others the add-on keeps in step."""
    seed = params.get("seed", {})
    seeded = {"seeded": True}
    group_values = dict(params.get("values") or {})
    uv = None
    if seed.get("albedo") or seed.get("normal") or seed.get("specular_map"):
        uv = g.socket(g.node("ShaderNodeUVMap", "Skin UV", {"uv_map": seed["uv_map"]}, extra=seeded), "UV", "VECTOR")
    group_inputs = {}
    albedo = None
    if seed.get("albedo"):
        albedo = g.image(uv, "albedo", label="Skin Albedo", extension="REPEAT")
        g.nodes[albedo.node].update(seeded)
        group_inputs["Albedo"] = albedo
    elif seed.get("albedo_color") is not None:
        group_values["Albedo"] = list(seed["albedo_color"])
    normal = None
    if seed.get("normal"):
        texture = g.image(uv, "normal", label="Skin Normal Texture", extension="REPEAT")
        g.nodes[texture.node].update(seeded)
        normal_map = g.node("ShaderNodeNormalMap", "Skin Normal Map", {"space": "TANGENT", "uv_map": seed["uv_map"]},
                            {"Color": texture}, extra=seeded)
        normal = g.socket(normal_map, "Normal", "VECTOR")
        group_inputs["Normal"] = normal
    if seed.get("specular_map"):
        texture = g.node("ShaderNodeTexImage", "Skin Specular Map", {"image": "@specular"}, {"Vector": uv},
                         extra=seeded)
        group_inputs["Shininess Map" if seed.get("specular_alpha") else "Specular Map"] = g.socket(
            texture, "Alpha" if seed.get("specular_alpha") else "Color", "FLOAT" if seed.get("specular_alpha") else "COLOR")
    baked = params.get("baked", {})
    if baked.get("curvature_image"):
        bake_uv = g.node("ShaderNodeUVMap", "Skin Curvature UV", {"uv_map": baked["uv_map"]})
        texture = g.image(g.socket(bake_uv, "UV", "VECTOR"), "curvature", label="Skin Curvature")
        # The texture holds the LUT's axis s = curvature x r_min: back to 1/mm for the group.
        group_inputs["Curvature"] = g.math("DIVIDE", texture, float(baked["min_radius_mm"]),
                                           label="Skin Curvature per mm")
    elif baked.get("curvature_attribute"):
        attribute = g.node("ShaderNodeAttribute", "Skin Curvature", {"attribute_type": "GEOMETRY",
                                                                    "attribute_name": baked["curvature_attribute"]})
        group_inputs["Curvature"] = g.socket(attribute, "Fac", "FLOAT")
    elif baked.get("curvature_constant") is not None:
        value = g.node("ShaderNodeValue", "Skin Curvature",
                       extra={"output_values": {"Value": float(baked["curvature_constant"])}})
        group_inputs["Curvature"] = g.socket(value, "Value", "FLOAT")
    for name in ("Red", "Green", "Blue") if baked.get("normal_images") else ():
        texture_uv = g.node("ShaderNodeUVMap", f"Skin Softened {name} UV", {"uv_map": baked["normal_uv"]})
        texture = g.image(g.socket(texture_uv, "UV", "VECTOR"), f"softened_{name.lower()}",
                          label=f"Skin Softened {name} Texture", extension="REPEAT")
        softened = g.node("ShaderNodeNormalMap", f"Skin Softened {name}", {"space": "TANGENT", "uv_map": baked["normal_uv"]},
                          {"Color": texture})
        group_inputs[f"{name} Normal"] = g.socket(softened, "Normal", "VECTOR")
    if baked.get("thickness_image"):
        thickness_uv = g.node("ShaderNodeUVMap", "Skin Thickness UV", {"uv_map": baked["thickness_uv"]})
        texture = g.image(g.socket(thickness_uv, "UV", "VECTOR"), "thickness", label="Skin Thickness")
        red = g.separate_color(texture, label="Skin Thickness Red")[0]
        if baked.get("thickness_encoding") == "code":  # exp(-d / d0), filtered as a transmittance is
            group_inputs["Thickness Code"] = red
        else:  # an older bake: d in mm (filtered linearly, as before), encoded here; no hit (>= 100 mm) is 0
            code = g.math("EXPONENT", g.math("MULTIPLY", red, -1.0 / float(baked["thickness_code_mm"]),
                                             label="-d / d0"), label="exp(-d / d0)")
            hit = g.math("LESS_THAN", red, float(baked["thickness_no_hit_mm"]) - 1e-3, label="Hit")
            group_inputs["Thickness Code"] = g.math("MULTIPLY", code, hit, label="Skin Thickness Code")
    material = g.group(GROUP_NODE, "material_group", params["interface"], group_inputs,
                       extra={"keep_values": True, "values": group_values})
    eevee = g.node("ShaderNodeOutputMaterial", "Skin Output EEVEE", {"target": "EEVEE"})
    g.link(material["EEVEE"], eevee, "Surface")
    cycles = g.node("ShaderNodeBsdfPrincipled", "Skin Cycles", {"subsurface_method": "RANDOM_WALK_SKIN"},
                    {"Subsurface Weight": 1.0, "Subsurface Scale": 1.0, "IOR": 1.4, "Subsurface IOR": 1.4,
                     "Subsurface Anisotropy": 0.0}, by_name=True,
                    extra={"keep_values": True, "mirror": {"Normal": [GROUP_NODE, "Normal"]}})
    # Cycles (and glTF, which follows group outputs back to the group's input values) read the
    # same controls: links, not drivers (a driver reading its own tree is a dependency cycle).
    for name in ("Subsurface Radius", "Roughness", "Specular IOR Level"):
        g.link(material[name], cycles, name)
    # The albedo through the group, clamped: what feeds the group's Albedo (a texture, a user's node) is
    # what the walk gets, up to 0.9 (glTF's exporter follows the link into the group to the texture).
    g.link(material["Cycles Base Color"], cycles, "Base Color")
    output = g.node("ShaderNodeOutputMaterial", "Skin Output Cycles", {"target": "CYCLES", "is_active_output": True})
    g.link(g.socket(cycles, "BSDF", "SHADER"), output, "Surface")
    for name in ("Diffuse", "Specular"):
        aov = g.node("ShaderNodeOutputAOV", f"Skin AOV {name}", {"aov_name": f"skin_{name.lower()}"})
        g.link(material[name], aov, "Color")
