"""Skin Light: direction and radiance of one scene light at the shading point.

One group per light type (``params["light_type"]``: SUN, POINT, SPOT or AREA), named
``Skin Light (Sun)`` etc.  The material drives its inputs from the light with drivers
(no Python auto-run needed).  ``Light Color`` arrives already scaled so that a white
Lambertian surface facing the light reflects ``Radiance`` (Blender's conventions, checked
against EEVEE: sun strength S gives S/pi; a point or spot light of power P at distance d
gives P / (4 pi^2 d^2); an area light P cos(theta_e) / (pi^2 d^2), approximated as a point
with the cosine lobe of a Lambertian emitter).  Spot cones use EEVEE's smoothstep blend.
Suns, points and spots also give the light's angular radius at the point (radians: half the sun's
angle; a point or spot light's radius over its distance), which widens the material's own specular.
"""

NAME = "Skin Light"
VERSION = 2
DESCRIPTION = "Direction towards one light and its radiance scale at the shading point"
TYPES = ("SUN", "POINT", "SPOT", "AREA")


def group_name(params):
    return f"{NAME} ({params['light_type'].title()})"


def build(g, params):
    kind = params["light_type"]
    if kind not in TYPES:
        raise ValueError(f"unknown light type {kind!r}")
    position = g.input("Position", "VECTOR", (0.0, 0.0, 0.0), hide_value=True,
                       description="Shading point, world space (Geometry > Position)")
    color = g.input("Light Color", "COLOR", (1.0, 1.0, 1.0, 1.0),
                    description="Colour x power x the type's constant (driven by the light)")
    if kind == "SUN":
        axis = g.input("Light Axis", "VECTOR", (0.0, 0.0, 1.0),
                       description="The sun's +Z axis, towards the sun (driven)")
        angle = g.input("Sun Angle", "FLOAT", 0.00918, min=0.0, max=3.1416,
                        description="The sun's angular diameter, radians (driven)")
        g.output("Direction", "VECTOR", g.normalize(axis, label="L"), description="Unit vector towards the light")
        g.output("Radiance", "COLOR", color, description="Reflected radiance of a white surface facing the light")
        g.output("Angular Radius", "FLOAT", g.math("MULTIPLY", angle, 0.5, label="Half Angle"),
                 description="The sun's angular radius, radians")
        return
    location = g.input("Light Location", "VECTOR", (0.0, 0.0, 1.0), description="The light's position (driven)")
    to_light = location - position
    distance2 = g.maximum(g.dot(to_light, to_light, label="d^2"), 1e-8, label="d^2 > 0")
    l = g.normalize(to_light, label="L")
    falloff = 1.0 / distance2
    if kind in ("SPOT", "AREA"):
        axis = g.input("Light Axis", "VECTOR", (0.0, 0.0, 1.0),
                       description="The light's +Z axis (it shines along -Z; driven)")
        cos_axis = g.dot(l, g.normalize(axis, label="Axis"), label="cos from axis")
        if kind == "SPOT":
            cos_half = g.input("Spot Cos Half Angle", "FLOAT", 0.7071, min=-1.0, max=1.0,
                               description="cos(spot size / 2) (driven)")
            blend = g.input("Spot Blend Width", "FLOAT", 0.05, min=0.0, max=2.0,
                            description="(1 - cos(spot size / 2)) x blend (driven); 0 is a hard edge")
            t = g.saturate((cos_axis - cos_half) / g.maximum(blend, 1e-6, label="Blend > 0"), label="Cone t")
            falloff = falloff * (t * t * (3.0 - 2.0 * t))
        else:
            falloff = falloff * g.maximum(cos_axis, 0.0, label="Emitter cosine")
    g.output("Direction", "VECTOR", l, description="Unit vector towards the light")
    g.output("Radiance", "COLOR", color * falloff,
             description="Reflected radiance of a white surface facing the light, falloff and cone included")
    if kind != "AREA":
        radius = g.input("Light Radius", "FLOAT", 0.1, min=0.0, max=1.0e6,
                         description="The light's radius, Blender units (driven)")
        g.output("Angular Radius", "FLOAT", g.math("DIVIDE", radius, g.math("SQRT", distance2, label="d"),
                                                   label="Radius / d"),
                 description="The light's angular radius at the point, radians (radius over distance)")
