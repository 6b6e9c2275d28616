"""Skin Wrap Lighting: Algorithm 1 of Yang & Wang (Green, GPU Gems ch. 16).

Loaded by the add-on, which calls ``build(g, params)`` with a recording
``skin_shading.core.nodegraph.Graph``.  Vectors are world space and need not
be unit length (they are normalised here; a zero vector gives N.L = 0).
Deviations from the paper's listing, each for stability:
- N.H is clamped to >= 0 before pow (a negative base is NaN or sign-flipped);
- a scatter width of 0 gives no terminator tint (smoothstep with equal edges
  is undefined; Map Range returns 0 there).
"""

NAME = "Skin Wrap Lighting"
VERSION = 2
DESCRIPTION = "Wrap lighting with a terminator tint (Algorithm 1): the cheap, level-of-detail skin look"


def build(g, params):
    albedo = g.input("Albedo", "COLOR", (0.8, 0.8, 0.8, 1.0), description="Skin colour (the albedo texture)")
    normal = g.input("Normal", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                     description="Shading normal, world space (Normal Map node or Geometry > Normal)")
    light = g.input("Light Direction", "VECTOR", (0.0, 0.0, 1.0),
                    description="Direction towards the light, world space (driven by the key light)")
    view = g.input("View Direction", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                   description="Direction towards the viewer, world space (Geometry > Incoming)")
    light_color = g.input("Light Color", "COLOR", (1.0, 1.0, 1.0, 1.0),
                          description="Light colour times strength (driven by the key light)")
    wrap = g.input("Wrap", "FLOAT", 0.5, min=0.0, max=1.0,
                   description="How far light wraps past the terminator: 0 is Lambert, 1 lights the whole sphere")
    width = g.input("Scatter Width", "FLOAT", 0.3, min=0.0, max=1.0,
                    description="Width of the reddish band at the terminator, in wrapped N.L; 0 turns the tint off")
    scatter_color = g.input("Scatter Color", "COLOR", (0.15, 0.0, 0.0, 1.0),
                            description="Colour added at the light-to-dark transition (Green's example: 0.15, 0, 0)")
    shininess = g.input("Shininess", "FLOAT", 40.0, min=0.0, max=100000.0,
                        description="Specular exponent of pow(N.H, shininess); the paper uses 40")
    spec_color = g.input("Specular Color", "COLOR", (0.094, 0.114, 0.173, 1.0),
                         description="Specular colour (the paper's Algorithm 2 value)")

    n = g.normalize(normal, label="N")
    l = g.normalize(light, label="L")
    n_dot_l = g.dot(n, l, label="N.L")
    wrapped = (n_dot_l + wrap) / (wrap + 1.0)
    diffuse = g.maximum(wrapped, 0.0, label="Diffuse")
    scatter = g.smoothstep(0.0, width, wrapped, label="Scatter Rise") * g.smoothstep(
        width * 2.0, width, wrapped, label="Scatter Fall")
    h = g.normalize(g.normalize(view, label="V") + l, label="H")
    n_dot_h = g.maximum(g.dot(n, h, label="N.H"), 0.0, label="N.H >= 0")
    specular = g.power(n_dot_h, shininess, label="Specular") * g.greater_than(wrapped, 0.0, label="Lit")
    diffuse_color = diffuse + scatter * scatter_color
    specular_color = specular * spec_color
    final = (diffuse_color * albedo + specular_color) * light_color

    g.output("Final Color", "COLOR", final, description="(diffuse + scatter * scatter colour) * albedo + specular, times the light")
    g.output("Diffuse", "FLOAT", diffuse, description="max((N.L + wrap) / (1 + wrap), 0)")
    g.output("Scatter", "FLOAT", scatter, description="Terminator tint weight (multiply by Scatter Color)")
    g.output("Specular", "FLOAT", specular, description="pow(max(N.H, 0), shininess), 0 where the wrapped N.L <= 0")
    g.output("Diffuse Color", "COLOR", diffuse_color,
             description="diffuse + scatter * scatter colour, per unit light, before the albedo")
    g.output("Specular Color", "COLOR", specular_color, description="specular * specular colour, per unit light")
