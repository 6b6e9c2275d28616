"""Skin Pre-Integrated: Algorithm 2 of Yang & Wang (Penner's pre-integrated skin).

Loaded by the add-on, which calls ``build(g, params)`` with a recording
``skin_shading.core.nodegraph.Graph``; ``params`` carries the LUT's axes
(``lut_width``, ``lut_height``, ``min_radius_mm``) so the lookup hits texel
centres exactly (see ``skin_shading.core.lut.LutAxes``).  With
``params["baked_normals"]`` the per-channel normals come in as three inputs
(the softened normal maps baked by ``skin_shading.core.normalmap``) instead of
being blended from the detailed and smooth normals; that variant is the group
``Skin Pre-Integrated (Baked Normals)``.

The paper's lines, as interpreted in shared/notes/technique.md:
  N_c = normalize(lerp(N_high, N_low, k_c))        per channel, red softest
  diffuse_c = LUT(N_c.L * 0.5 + 0.5, curvature).c  one (bilinear) lookup per channel
  specular = pow(saturate(N_high.H), 40 * 128 * specAlpha) * specColor
  final = lerp(diffuse, ambient, lerpAmount) * albedo + specular
"""

NAME = "Skin Pre-Integrated"
VERSION = 3
DESCRIPTION = "Pre-integrated skin diffusion with per-channel normals (Algorithm 2)"


def _normals(params):
    """'blend' (detailed and smooth normals mixed per channel), 'baked' or 'single' (one normal, one lookup)."""
    mode = params.get("normals") or ("baked" if params.get("baked_normals") else "blend")
    if mode not in ("blend", "baked", "single"):
        raise ValueError(f"unknown normals mode {mode!r}")
    return mode


def group_name(params):
    """One group per normals mode and LUT: a group's texel constants and image belong to one LUT."""
    name = {"blend": NAME, "baked": f"{NAME} (Baked Normals)", "single": f"{NAME} (Single Normal)"}[_normals(params)]
    tag = params.get("lut_tag")
    return f"{name} [{tag}]" if tag else name


def build(g, params):
    width, height = params["lut_width"], params["lut_height"]
    min_radius_mm = params["min_radius_mm"]

    albedo = g.input("Albedo", "COLOR", (0.8, 0.8, 0.8, 1.0), description="Skin colour (the albedo texture)")
    normal = g.input("Normal", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                     description="Detailed normal, world space (Normal Map node); used unchanged for specular")
    light = g.input("Light Direction", "VECTOR", (0.0, 0.0, 1.0),
                    description="Direction towards the light, world space (driven by the key light)")
    view = g.input("View Direction", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                   description="Direction towards the viewer, world space (Geometry > Incoming)")
    light_color = g.input("Light Color", "COLOR", (1.0, 1.0, 1.0, 1.0),
                          description="Light colour times strength (driven by the key light)")
    curvature = g.input("Curvature", "FLOAT", 0.1, min=0.0, max=1.0e6,
                        description=f"Surface curvature 1/r in 1/mm (0 is flat; the LUT covers r >= {min_radius_mm:g} mm)")
    mode = _normals(params)
    baked = mode == "baked"
    if mode == "single":
        pass
    elif baked:
        channel_normals = [
            g.input(f"{channel} Normal", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                    description=f"World-space normal from the {channel.lower()}-softened normal map")
            for channel in ("Red", "Green", "Blue")
        ]
    else:
        smooth_normal = g.input("Smooth Normal", "VECTOR", (0.0, 0.0, 1.0), hide_value=True,
                                description="Smooth normal, world space (Geometry > Normal, or a blurred normal map)")
        soften = [
            g.input("Red Softening", "FLOAT", 1.0, min=0.0, max=1.0,
                    description="Blend from the detailed (0) to the smooth (1) normal for red, which scatters farthest"),
            g.input("Green Softening", "FLOAT", 0.22, min=0.0, max=1.0,
                    description="Blend from the detailed (0) to the smooth (1) normal for green"),
            g.input("Blue Softening", "FLOAT", 0.14, min=0.0, max=1.0,
                    description="Blend from the detailed (0) to the smooth (1) normal for blue"),
        ]
    spec_alpha = g.input("Specular Alpha", "FLOAT", 1.0 / 128.0, min=0.0, max=1.0,
                         description="Specular map alpha: shininess = 40 * 128 * alpha (1/128 gives 40)")
    spec_color = g.input("Specular Color", "COLOR", (0.094, 0.114, 0.173, 1.0),
                         description="Specular colour (the paper's 0.094, 0.114, 0.173)")
    ambient = g.input("Ambient Color", "COLOR", (0.05, 0.05, 0.05, 1.0),
                      description="Ambient (world) light colour")
    ambient_amount = g.input("Ambient Amount", "FLOAT", 0.0, min=0.0, max=1.0,
                             description="The paper's lerpAmount: blend of the lit diffuse towards the ambient colour")

    n_high = g.normalize(normal, label="N High")
    n_low = g.normalize(smooth_normal, label="N Low") if mode == "blend" else None
    l = g.normalize(light, label="L")
    # The LUT is read with an explicit bilinear filter over Closest lookups at texel centres:
    # Linear image nodes use mipmaps in EEVEE, which would blur the LUT wherever N.L changes
    # fast on screen.  Grid coordinates: column t (W - 1), row s (H - 1); see LutAxes.
    s = g.saturate(curvature * float(min_radius_mm), label="Curvature Axis")
    row0, row_frac = g.texel(s, height, "Row")
    v0 = g.multiply_add(row0, 1.0 / height, 0.5 / height, label="v0")
    v1 = g.multiply_add(row0, 1.0 / height, 1.5 / height, label="v1")
    if mode == "single":
        # One normal for every channel: one bilinear lookup reads all three.
        t = g.multiply_add(g.dot(n_high, l, label="N.L"), 0.5, 0.5, label="LUT t")
        col0, col_frac = g.texel(t, width, "Column")
        u0 = g.multiply_add(col0, 1.0 / width, 0.5 / width, label="u0")
        u1 = g.multiply_add(col0, 1.0 / width, 1.5 / width, label="u1")
        taps = {}
        for name, u, v in (("00", u0, v0), ("10", u1, v0), ("01", u0, v1), ("11", u1, v1)):
            taps[name] = g.image(g.combine_xyz(u, v, 0.0, label=f"uv {name}"), "lut", interpolation="Closest",
                                 label=f"LUT {name}")
        bottom = g.mix(col_frac, taps["00"], taps["10"], kind="COLOR", label="Bottom")
        top = g.mix(col_frac, taps["01"], taps["11"], kind="COLOR", label="Top")
        diffuse = g.mix(row_frac, bottom, top, kind="COLOR", label="Diffuse")
    else:
        channels = []
        for channel, index in (("Red", 0), ("Green", 1), ("Blue", 2)):
            if baked:
                n_c = g.normalize(channel_normals[index], label=f"N {channel}")
            else:
                n_c = g.normalize(g.mix(soften[index], n_high, n_low, label=f"Soften {channel}"), label=f"N {channel}")
            t = g.multiply_add(g.dot(n_c, l, label=f"N.L {channel}"), 0.5, 0.5, label=f"LUT t {channel}")
            col0, col_frac = g.texel(t, width, f"Column {channel}")
            u0 = g.multiply_add(col0, 1.0 / width, 0.5 / width, label=f"u0 {channel}")
            u1 = g.multiply_add(col0, 1.0 / width, 1.5 / width, label=f"u1 {channel}")

            def fetch(u, v, name, index=index):
                texel = g.image(g.combine_xyz(u, v, 0.0, label=f"uv {name}"), "lut", interpolation="Closest",
                                label=f"LUT {name}")
                return g.separate_color(texel, label=f"{name} channels")[index]

            bottom = g.mix(col_frac, fetch(u0, v0, f"{channel} 00"), fetch(u1, v0, f"{channel} 10"), kind="FLOAT",
                           label=f"Bottom {channel}")
            top = g.mix(col_frac, fetch(u0, v1, f"{channel} 01"), fetch(u1, v1, f"{channel} 11"), kind="FLOAT",
                        label=f"Top {channel}")
            channels.append(g.mix(row_frac, bottom, top, kind="FLOAT", label=f"LUT {channel}"))
        diffuse = g.combine_color(*channels, label="Diffuse")

    h = g.normalize(g.normalize(view, label="V") + l, label="H")
    shininess = spec_alpha * (40.0 * 128.0)
    specular = g.power(g.saturate(g.dot(n_high, h, label="N.H")), shininess, label="Specular") * spec_color
    lit = g.mix(ambient_amount, diffuse * light_color, ambient, kind="COLOR", label="Ambient Blend")
    final = lit * albedo + specular * light_color

    g.output("Final Color", "COLOR", final, description="lerp(diffuse * light, ambient, amount) * albedo + specular * light")
    g.output("Diffuse", "COLOR", diffuse, description="The LUT's pre-integrated diffuse per channel")
    g.output("Specular", "COLOR", specular, description="pow(saturate(N.H), shininess) * specular colour")
