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
material is fully analytic: no shadows, no world) and ``shadows`` (use the visibility).
"""

NAME = "Skin Light Mix"
VERSION = 1
DESCRIPTION = "One light's skin diffuse and specular, combined with EEVEE's shadows"


def group_name(params):
    parts = []
    if params.get("shadows"):
        parts.append("Shadowed")
    if not params.get("eevee_lambert"):
        parts.append("Analytic")
    return f"{NAME} ({', '.join(parts)})" if parts else NAME


def build(g, params):
    shadows = bool(params.get("shadows"))
    eevee_lambert = bool(params.get("eevee_lambert")) or shadows
    diffuse = g.input("Diffuse", "COLOR", (0.0, 0.0, 0.0, 1.0),
                      description="The skin diffuse of this light per unit radiance (the group's Diffuse)")
    specular = g.input("Specular", "COLOR", (0.0, 0.0, 0.0, 1.0),
                       description="The specular of this light per unit radiance, specular colour included")
    radiance = g.input("Radiance", "COLOR", (1.0, 1.0, 1.0, 1.0), description="The light's radiance (Skin Light)")
    light = g.input("Light Direction", "VECTOR", (0.0, 0.0, 1.0), description="Unit vector towards the light")
    if eevee_lambert:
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
        facing = g.smoothstep(0.0, width, g.dot(g.normalize(geometry_normal, label="N_geo"), light,
                                                label="N_geo.L"), label="Facing")
        scatter_visibility = g.maximum(visibility, 1.0 - facing, label="V'")
        scatter = radiance * (scatter_visibility * diffuse - visibility * lambert)
        specular_out = radiance * (visibility * specular)
    else:
        scatter = radiance * (diffuse - lambert) if eevee_lambert else radiance * diffuse
        specular_out = radiance * specular
    g.output("Scatter", "COLOR", scatter, description="Add to EEVEE's diffuse lighting, then multiply by albedo")
    g.output("Specular", "COLOR", specular_out, description="Add after the albedo")
