"""Skin Transmission: one light's light through a thin part (an ear, a nostril's wing, an eyelid).

Diffusion across a slab of thickness d (``skin_shading.core.transmission``, TECHNICAL.md "Transmission"),
per channel, with l the diffusion length and u = exp(-d / l):

    T = min(C1 u / (1 - C2 u^2), 1)          (= sinh((z0 + zb) / l) / sinh((d + 2 zb) / l))

C1, C2 and m / l (m the profile's mean scattering distance, mm) are quartic fits in the material's albedo
A (clamped to [0.5, 0.9]) of Cycles' calibrated walk.  The thickness arrives as the baked map's code
c = exp(-d / d0) (d0 = ``code_mm``), filtered by the texture lookup as a transmittance is, so
u = c^(d0 (m / l) / (m k)), k the Scatter Scale (a live control: every length scales with it); a texel
whose ray hit nothing is c = 0, so u = 0 and T = 0 at every scale.

The far face's irradiance is taken from the near face's smooth normal with a wrap, E = saturate((-N.L +
wrap) / (1 + wrap)): 1 for a light straight behind, 0 from N.L = wrap on.  The group outputs T x E x
Radiance; the material adds it to the diffuse light (before the albedo).  EEVEE's shadows cannot say
whether the far face is lit, so the term ignores occluders: the thickness bounds it.

``params``: ``mean_distance_mm`` (R, G, B), ``fits`` ({"inverse_length", "c1", "c2"}: polynomial
coefficients, highest power first), ``albedo_range`` (min, max), ``code_mm`` (d0), ``owner`` (the
material: the group is per material, since it carries the material's profile as constants).
``skin_shading.core.transmission.transmission`` is its numpy twin.
"""

import struct

NAME = "Skin Transmission"
VERSION = 2
DESCRIPTION = "One light's light through a thin part: diffusion's slab transmittance T(d) x the far side's irradiance"

#: The far side's irradiance wrap (the Wrap input's default).
WRAP = 0.3


def _polynomial(g, x, coeffs, name):
    """sum_j c_j x^(n-j) per channel by Horner's rule: one Vector Math Multiply Add a power."""
    # Rounded to float32 here, as the node stores them, so that the tree reads back as its source.
    coeffs = [struct.unpack("f", struct.pack("f", float(c)))[0] for c in coeffs]
    value = None
    for index, c in enumerate(coeffs[1:], start=1):
        first = (coeffs[0],) * 3 if value is None else value
        node = g.node("ShaderNodeVectorMath", f"{name} Horner {index}", {"operation": "MULTIPLY_ADD"},
                      {"Vector": x, "Vector_001": first, "Vector_002": (c,) * 3})
        value = g.socket(node, "Vector", "VECTOR")
    return value


def build(g, params):
    m = [float(v) for v in params["mean_distance_mm"]]
    fits = params["fits"]
    low, high = (float(v) for v in params["albedo_range"])
    code_mm = float(params["code_mm"])
    if len(m) != 3 or min(m) <= 0:
        raise ValueError("Skin Transmission needs the profile's three positive mean distances (mm)")
    code = g.input("Thickness Code", "FLOAT", 0.0, min=0.0, max=1.0,
                   description=f"The baked thickness map's code exp(-d / {code_mm:g} mm), filtered (0: no hit)")
    albedo = g.input("Albedo", "COLOR", (0.8, 0.8, 0.8, 1.0), description="The material's albedo (the tail's length follows it)")
    scale = g.input("Scatter Scale", "FLOAT", 1.0, min=1e-3, max=1.0e3,
                    description="The profile's scale k: every length of the slab's diffusion scales with it")
    normal = g.input("Normal", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                     description="Smooth geometric normal of the near (seen) face, world space")
    light = g.input("Light Direction", "VECTOR", (0.0, 0.0, 1.0), description="Unit vector towards the light")
    radiance = g.input("Radiance", "COLOR", (1.0, 1.0, 1.0, 1.0), description="The light's radiance (Skin Light)")
    wrap = g.input("Wrap", "FLOAT", WRAP, min=0.0, max=1.0,
                   description="How far past the terminator the far side's light reaches (N.L below which it shows)")
    a = g.vmath("MAXIMUM", g.vmath("MINIMUM", albedo, (high,) * 3, label="A <= max"), (low,) * 3, label="A clamped")
    inverse_length = _polynomial(g, a, fits["inverse_length"], "m / l")
    c1 = _polynomial(g, a, fits["c1"], "C1")
    c2 = _polynomial(g, a, fits["c2"], "C2")
    # u = c^(d0 / (k l)) per channel: Vector Math has no power in 4.2, so three Math Power nodes.
    per_scale = g.math("DIVIDE", 1.0, g.maximum(scale, 1e-3, label="k > 0"), label="1 / k")
    exponent = g.vmath("SCALE", g.vmath("MULTIPLY", inverse_length, tuple(code_mm / v for v in m), label="d0 / l"),
                       scale=per_scale, label="d0 / (k l)")
    parts = g.separate_color(exponent, label="Exponent RGB")
    code = g.saturate(code, label="c in [0, 1]")
    u = g.combine_xyz(*(g.power(code, e, label=f"u {ch}") for ch, e in zip("RGB", parts)), label="u = exp(-d / kl)")
    denominator = g.vmath("SUBTRACT", (1.0, 1.0, 1.0), g.vmath("MULTIPLY", c2, g.vmath("MULTIPLY", u, u, label="u^2"),
                                                               label="C2 u^2"), label="1 - C2 u^2")
    total = g.vmath("MINIMUM", g.vmath("DIVIDE", g.vmath("MULTIPLY", c1, u, label="C1 u"), denominator,
                                       label="C1 u / (1 - C2 u^2)"), (1.0, 1.0, 1.0), label="T")
    cosine = g.dot(g.normalize(normal, label="N"), light, label="N.L")
    irradiance = g.saturate(g.math("DIVIDE", g.math("SUBTRACT", wrap, cosine, label="wrap - N.L"),
                                   g.math("ADD", wrap, 1.0, label="1 + wrap"), label="(wrap - N.L) / (1 + wrap)"),
                            label="Back Irradiance")
    g.output("Transmission", "COLOR",
             g.vmath("SCALE", g.vmath("MULTIPLY", total, radiance, label="T x Radiance"), scale=irradiance,
                     label="Transmission"),
             description="T(d) x the far side's irradiance x Radiance: add to the diffuse light, then x albedo")
    g.output("Transmittance", "COLOR", total, description="T(d) per channel: the share of the light that crosses")
