"""Skin Light Mix: one light's share of the skin material, on top of EEVEE's own lighting.

EEVEE lights the material through a Diffuse BSDF (Shader to RGB) with the Lambert normal:
that brings every light's falloff, EEVEE's shadows and the world.  Each light then adds
``Radiance x (V' x Diffuse - V x saturate(N_s.L))``: its skin diffuse (the LUT, or wrap
lighting) in place of the Lambert term EEVEE already counted.  ``V`` is the visibility the
material reads off EEVEE's Lambert lighting (lit / unshadowed, clamped); ``V'`` ignores
shadows near and past the terminator (``max(V, 1 - smoothstep(0, w, N.L))``), where a
convex surface shadows itself and light scattered from the lit side must still show:
no dark rims, and nothing is divided by N.L.

Variants (``params``): ``eevee_lambert`` (subtract the Lambert term EEVEE adds; off when the
material is fully analytic: no shadows, no world), ``shadows`` (use the visibility) and
``shadow_scatter`` (Penner's penumbra scattering: the visibility is looked up, per channel, in
the shadow LUT of ``skin_shading.core.lut.generate_shadow_lut`` for the penumbra width, and the
skin diffuse is multiplied by that softer, redder visibility S instead: V' = max(S, 1 - facing),
as Penner composes it; S(0) = 0 and S(1) = 1, so lit skin and the umbra are as without it;
``params`` then carries the LUT's axes).

``material_instance`` (the skin material's per-light instances, ``... Material Instance``): what the material
computes once takes the place of what the group would compute again for each light, because EEVEE's compiler
does not merge the repeats: the geometry normal comes in as a unit vector, the Lambert term as ``Lambert``
(saturate(N_s.L), which the material's visibility estimate needs too), and the light's Diffuse and Specular
factors (Light > Influence) as inputs that the group folds into its scalars, so that the outputs arrive
scaled:  Scatter = f_d x Radiance x (V' x Diffuse - V x Lambert), Specular = f_s x Radiance x V x Specular.
"""

import math

NAME = "Skin Light Mix"
VERSION = 3
DESCRIPTION = "One light's skin diffuse and specular, combined with EEVEE's shadows"


def group_name(params):
    parts = []
    if params.get("shadows"):
        parts.append("Shadowed")
    if params.get("shadows") and params.get("shadow_scatter"):
        parts.append("Penumbra Scattering")
    if not params.get("eevee_lambert"):
        parts.append("Analytic")
    if params.get("material_instance"):
        parts.append("Material Instance")
    return f"{NAME} ({', '.join(parts)})" if parts else NAME


def build(g, params):
    shadows = bool(params.get("shadows"))
    eevee_lambert = bool(params.get("eevee_lambert")) or shadows
    instance = bool(params.get("material_instance"))
    diffuse = g.input("Diffuse", "COLOR", (0.0, 0.0, 0.0, 1.0),
                      description="The skin diffuse of this light per unit radiance (the group's Diffuse)")
    specular = g.input("Specular", "COLOR", (0.0, 0.0, 0.0, 1.0),
                       description="The specular of this light per unit radiance, specular colour included")
    radiance = g.input("Radiance", "COLOR", (1.0, 1.0, 1.0, 1.0), description="The light's radiance (Skin Light)")
    light = g.input("Light Direction", "VECTOR", (0.0, 0.0, 1.0), description="Unit vector towards the light")
    if instance:
        diffuse_factor = g.input("Diffuse Factor", "FLOAT", 1.0, min=0.0, max=1.0e6,
                                 description="The light's Influence > Diffuse factor (driven)")
        specular_factor = g.input("Specular Factor", "FLOAT", 1.0, min=0.0, max=1.0e6,
                                  description="The light's Influence > Specular factor (driven)")
    if eevee_lambert and instance:
        lambert = g.input("Lambert", "FLOAT", 1.0, min=0.0, max=1.0,
                          description="saturate(N_s.L) of the Diffuse BSDF's normal N_s that EEVEE lights")
    elif eevee_lambert:
        lambert_normal = g.input("Lambert Normal", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                                 description="The normal of the Diffuse BSDF that EEVEE lights (world space)")
        lambert = g.saturate(g.dot(g.normalize(lambert_normal, label="N_s"), light, label="N_s.L"), label="Lambert")
    if shadows:
        geometry_normal = g.input("Geometry Normal", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                                  description="Smooth geometric normal (Geometry > Normal)")
        visibility = g.input("Visibility", "FLOAT", 1.0, min=0.0, max=1.0,
                             description="Fraction of the light that reaches the point (EEVEE's shadows)")
        width = g.input("Terminator Width", "FLOAT", 0.15, min=0.0, max=1.0,
                        description="N.L below which shadows are taken as self-shadowing and ignored")
        n_geo = geometry_normal if instance else g.normalize(geometry_normal, label="N_geo")
        facing = g.smoothstep(0.0, width, g.dot(n_geo, light, label="N_geo.L"), label="Facing")
        shadow = visibility
        if params.get("shadow_scatter"):
            penumbra = g.input("Penumbra Width", "FLOAT", 20.0, min=0.001, max=10000.0,
                               description="Width of the shadow's penumbra on the skin, mm (FaceWorks uses 8-100)")
            width, height = params["shadow_lut_width"], params["shadow_lut_height"]
            w_min, w_max = params["shadow_min_mm"], params["shadow_max_mm"]
            # Row: log(w / w_min) / log(w_max / w_min), clamped; column: the visibility.  Explicit bilinear.
            clamped = g.math("MINIMUM", g.maximum(penumbra, w_min, label="w >= min"), w_max, label="w <= max")
            row_coord = g.math("LOGARITHM", clamped / w_min, 2.718281828459045, label="ln(w / min)") * (
                1.0 / math.log(w_max / w_min))
            row0, row_frac = g.texel(g.saturate(row_coord, label="Row t"), height, "Row")
            col0, col_frac = g.texel(visibility, width, "Column")
            taps = {}
            for name, col_offset, row_offset in (("00", 0.5, 0.5), ("10", 1.5, 0.5), ("01", 0.5, 1.5), ("11", 1.5, 1.5)):
                u = g.multiply_add(col0, 1.0 / width, col_offset / width, label=f"u {name}")
                v = g.multiply_add(row0, 1.0 / height, row_offset / height, label=f"v {name}")
                taps[name] = g.image(g.combine_xyz(u, v, 0.0, label=f"uv {name}"), "shadow_lut",
                                     interpolation="Closest", label=f"Shadow LUT {name}")
            bottom = g.mix(col_frac, taps["00"], taps["10"], kind="COLOR", clamp_factor=False, label="Bottom")
            top = g.mix(col_frac, taps["01"], taps["11"], kind="COLOR", clamp_factor=False, label="Top")
            shadow = g.mix(row_frac, bottom, top, kind="COLOR", clamp_factor=False, label="Scattered Visibility")
        # Penner's composition: the skin diffuse times the (scattered, per channel) shadow, which is
        # ignored past the terminator; EEVEE already counted V x Lambert.
        if shadow is visibility:
            scatter_visibility = g.maximum(shadow, 1.0 - facing, label="V'")
        else:  # per channel
            scatter_visibility = g.vmath("MAXIMUM", shadow, 1.0 - facing, label="V'")
        if instance:  # the factors folded into the scalars: fewer colour operations
            scatter = radiance * (diffuse * (scatter_visibility * diffuse_factor)
                                  - visibility * lambert * diffuse_factor)
            specular_out = radiance * (specular * (visibility * specular_factor))
        else:
            scatter = radiance * (scatter_visibility * diffuse - visibility * lambert)
            specular_out = radiance * (visibility * specular)
    elif instance:
        scatter = radiance * (diffuse * diffuse_factor - lambert * diffuse_factor) if eevee_lambert else (
            radiance * (diffuse * diffuse_factor))
        specular_out = radiance * (specular * specular_factor)
    else:
        scatter = radiance * (diffuse - lambert) if eevee_lambert else radiance * diffuse
        specular_out = radiance * specular
    g.output("Scatter", "COLOR", scatter, description="Add to EEVEE's diffuse lighting, then multiply by albedo")
    g.output("Specular", "COLOR", specular_out, description="Add after the albedo")
