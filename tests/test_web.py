"""The three.js skin material (web/) against EEVEE, in a real browser (issue 26, item 3).

One scene (tests/tools/web_scene.py: a 20 mm sphere with a bumpy normal map, baked curvature and softened
normals, one sun with and without a shadow cast by a box, a uniform world, the exported perspective camera)
rendered by EEVEE (Standard view transform, 1 sample, no pixel filter, linear float EXR) and, from the exported
.glb, by web/check.html in headless Chromium (puppeteer-core from web/node_modules driving /usr/bin/chromium;
WebGL 2 through SwiftShader; an RGBA32F render target read back, no output transform, no MSAA, 128^2).

Tolerances are the issue's: diffuse only, mean |d| <= 1/255 and p99 <= 4/255 over the sphere; with specular,
mean <= 2/255; with a shadow, the diffuse bounds outside a 3 px band around the shadow's edges.  "Over the
sphere" is the browser's mask of the skin mesh shrunk by 1 px: silhouette pixels show the world in one
renderer and the sphere in the other wherever the rasterisers' coverage rules disagree.

Bad input (item 7) and schema 2's thickness on edited copies of the same export (its JSON changed, a
sidecar deleted): no Blender frame more.  Every page job runs in one browser session (``answers``).

Marked ``browser``: ./run test runs it on 5.2 only (nothing in it depends on the Blender version but the
export, which test_gltf.py checks on every version).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import missing

from evaluation import web_compare
from evaluation.web_compare import LEVEL, frame as _frame, stats as _stats
from skin_shading.core.profile import DEON_SKIN

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def served(tmp_path_factory, bpy_module):
    """The EEVEE frames and the export (web_scene.py in a subprocess), and an HTTP server over web/ and them.
    node, web/node_modules or Chromium missing: a skip locally, a failure under CI."""
    reason = web_compare.browser_missing()
    if reason:
        missing(reason)
    out = tmp_path_factory.mktemp("web_scene")
    scene = web_compare.make_scene(out, "sphere")
    with web_compare.Server(tmp_path_factory.mktemp("web_root"), out) as server:
        yield {"out": out, "url": server.url, "scene": scene}


def _drive(served, jobs, tmp_path):
    return web_compare.drive(served["url"], jobs, tmp_path)


def _floats(text, shape):
    return web_compare.floats(text, shape)


def _case(served, name, **extra):
    return web_compare.case_job(served["scene"], name, **extra)


_RENDER_NAMES = ("diffuse", "specular", "shadow", "break_lut", "break_red", "diffuse_again")


def _render_jobs(served):
    return [_case(served, "diffuse"), _case(served, "specular"), _case(served, "shadow"),
            _case(served, "diffuse", debugBreak="lut"), _case(served, "diffuse", debugBreak="red_detailed"),
            _case(served, "diffuse", debugBreak="none")]


@pytest.fixture(scope="module")
def answers(served, tmp_path_factory):
    """Every page job of the module in one browser session (a launch and the check page's load cost
    seconds each on SwiftShader): the cases and breaks, the GLSL probes, the bad input.  name -> result."""
    groups = {"render": _render_jobs(served), "lut": _lut_jobs(served), "twins": _twin_jobs(),
              "bad_input": _bad_input_jobs(served), "softened": [_softened_job(served)], "lights": [_case(
                  served, "specular", sun={**served["scene"]["sun"], "shadow": False, "split": 2}, zeroLights=True)]}
    jobs = [job for group in groups.values() for job in group]
    answer = _drive(served, jobs, tmp_path_factory.mktemp("web_drive"))
    results, out = iter(answer["results"]), {"info": answer["info"]}
    for name, group in groups.items():
        out[name] = [next(results) for _ in group]
    return out


@pytest.fixture(scope="module")
def rendered(served, answers):
    """The cases and breaks: the browser's frames, EEVEE's."""
    frames = dict(zip(_RENDER_NAMES, (_frame(r) for r in answers["render"])))
    eevee = {name: np.load(served["out"] / f"eevee_{name}.npy").astype(np.float64) for name in served["scene"]["cases"]}
    return {"frames": frames, "eevee": eevee, "info": answers["info"], "notes": answers["render"][0]["notes"]}


def test_diffuse_matches_eevee(rendered):
    """Diffuse only (Specular Intensity 0): the LUT, the curvature map, the three softened normals in
    MikkTSpace's frame, EEVEE's Lambert and world term."""
    color, mask = rendered["frames"]["diffuse"]
    stats = _stats(color, rendered["eevee"]["diffuse"], mask)
    print("diffuse", stats, rendered["info"]["renderer"])
    assert rendered["notes"] == []
    assert stats["pixels"] > 4000  # the sphere fills the frame's middle
    assert stats["mean"] <= 1.0 and stats["p99"] <= 4.0, stats


def test_specular_matches_eevee(rendered):
    """The physical specular (GGX, skin's Fresnel, the uniform world's reflection) on top."""
    color, mask = rendered["frames"]["specular"]
    stats = _stats(color, rendered["eevee"]["specular"], mask)
    print("specular", stats)
    assert stats["mean"] <= 2.0, stats
    # The specular case differs from the diffuse one: the highlight is there in both renderers.
    assert np.abs(rendered["eevee"]["specular"] - rendered["eevee"]["diffuse"])[..., :3][mask].max() > 20 * LEVEL


def test_shadow_matches_eevee_outside_its_edges(rendered):
    """A sun casting the box's shadow: three's shadow map against EEVEE's virtual shadow maps, the visibility
    the material estimates, the penumbra LUT.  Edges differ between any two shadow maps: a 3 px band around
    either renderer's shadow edge is left out and its own mean reported."""
    color, mask = rendered["frames"]["shadow"]
    eevee = rendered["eevee"]["shadow"][..., :3]
    in_eevee, in_browser, band = web_compare.shadow_band(rendered["eevee"]["diffuse"], eevee,
                                                         rendered["frames"]["diffuse"][0], color)
    assert (in_eevee & mask).sum() > 100 and (in_browser & mask).sum() > 100  # the shadow falls on the sphere
    outside = _stats(color, eevee, mask & ~band)
    inside = _stats(color, eevee, mask & band)
    print("shadow outside the band", outside, "band", inside)
    assert outside["mean"] <= 1.0 and outside["p99"] <= 4.0, outside


def test_every_light_is_summed_once(rendered, answers):
    """The sun as two suns of half its strength, with a point and a spot light of no power besides: the
    same frame as the one sun's (specular case).  The loops over lights are unrolled with each light in a
    constant slot (SkinMaterial.js onBeforeCompile): a slot given twice, a light left out, or a point or
    spot light written over the sun would show.  Equal to float32 rounding: the sums of two halves of
    radiances <= 1 differ by a few ulps, 1e-6 allowed."""
    split, mask = _frame(answers["lights"][0])
    one = rendered["frames"]["specular"][0]
    error = float(np.abs(split - one)[mask].max())
    print("two half suns and two dark lights against one sun: max", error)
    assert error <= 1e-6, error


def test_the_comparison_catches_a_wrong_lut_and_a_wrong_red_normal(rendered):
    """The breaks the comparison must see (web/SkinMaterial.js DEBUG_BREAKS, switched by the test only):
    the LUT replaced by saturate(N.L), and red reading the detailed normal instead of its softened one."""
    eevee = rendered["eevee"]["diffuse"]
    for name in ("break_lut", "break_red"):
        color, mask = rendered["frames"][name]
        stats = _stats(color, eevee, mask)
        print(name, stats)
        assert stats["mean"] > 1.0 or stats["p99"] > 4.0, (name, stats)
    # The debug switch is reset: the same frame as before the breaks.
    assert np.array_equal(rendered["frames"]["diffuse_again"][0], rendered["frames"]["diffuse"][0])


def _softened_files(served):
    """The export's softened normal maps as numpy reads them (OpenImageIO, top row first: texel row 0 of
    the material's textures, glTF's v = 0), rgb in [0, 1]: red, green, blue."""
    import OpenImageIO as oiio

    files = served["scene"]["files"]
    maps = []
    for channel in ("red", "green", "blue"):
        name = next(f for f in files if f.endswith(f"_normal_{channel}.png"))
        maps.append(oiio.ImageBuf(str(served["out"] / name)).get_pixels(oiio.FLOAT)[..., :3].astype(np.float64))
    return maps


def _softened_job(served):
    height, width = _softened_files(served)[0].shape[:2]
    u, v = np.meshgrid((np.arange(width) + 0.5) / width, (np.arange(height) + 0.5) / height)
    values = np.zeros((3, height * width, 4), dtype=np.float32)
    for which in range(3):
        values[which, :, 0], values[which, :, 1], values[which, :, 2] = u.ravel(), v.ravel(), which
    return {"call": "probe", "args": {"mode": "softened", "model": "/out/scene.glb", "values": values.ravel().tolist()}}


def test_packed_softened_normals_decode_to_the_files(served, answers):
    """The three softened normal maps packed into two textures at load (SkinMaterial.js packSoftenedNormals:
    red xy + green xy, blue xyz + green z; two fetches a pixel where three were) and decoded as the material
    decodes them (skin_glsl.js skinSoftenedNormals), read at every texel's centre of level 0, against the
    files: green and blue exactly (float32 texels fetched at their centres: 1e-6 allowed for rgb * 2 - 1
    in float32), red's x and y too, and red's z as the formula sqrt(1 - x^2 - y^2) gives it from the file's
    own x and y, in numpy (the file's z, not unit to 16 bits, is not what the shader can rebuild; how far
    that is from the file's z is printed).  A channel taken from the wrong map or place shows here, where
    the frames hardly move (green's z read from blue's: diffuse mean 0.107 -> 0.141 levels, inside the bound)."""
    red, green, blue = (m * 2.0 - 1.0 for m in _softened_files(served))
    answer = answers["softened"][0]
    assert answer["values"] is not None, "the material did not pack the softened normals"
    n = red.shape[0] * red.shape[1]
    got = _floats(answer["values"], (3, n, 4))[..., :3].astype(np.float64)
    rebuilt = red.reshape(n, 3).copy()
    rebuilt[:, 2] = np.sqrt(np.maximum(1.0 - rebuilt[:, 0] ** 2 - rebuilt[:, 1] ** 2, 0.0))
    errors = [float(np.abs(got[i] - want).max()) for i, want in
              enumerate((rebuilt, green.reshape(n, 3), blue.reshape(n, 3)))]
    print("packed softened normals vs the files: max |d| red, green, blue", errors,
          "red's rebuilt z vs the file's z: max", float(np.abs(rebuilt[:, 2] - red.reshape(n, 3)[:, 2]).max()))
    assert max(errors) <= 1e-6, errors


def _lut_inputs(served):
    from skin_shading.core.lut import LutAxes

    lut_name = next(f for f in served["scene"]["files"] if f.endswith("_lut.png") and "shadow" not in f)
    data = np.load(served["out"] / "lut.npy")[..., :3]
    axes = LutAxes(data.shape[1], data.shape[0], 1.0)
    rng = np.random.default_rng(3)
    ndotl = np.concatenate([rng.uniform(-1.0, 1.0, 500), [-1.0, 1.0, 0.0]])
    curvature = np.concatenate([rng.uniform(0.0, 1.2, 500), [0.0, 1.0, 0.05]])  # past 1/r_min: clamped
    values = np.zeros((ndotl.size, 4), dtype=np.float32)
    values[:, 0], values[:, 1] = ndotl, curvature
    return lut_name, data, axes, values


def _lut_jobs(served):
    lut_name, _, axes, values = _lut_inputs(served)
    return [{"call": "probe", "args": {"mode": mode, "values": values.ravel().tolist(), "lutUrl": f"/out/{lut_name}",
                                       "lutSize": [axes.width, axes.height], "lutMinRadiusMm": 1.0}}
            for mode in ("lut", "lut_filtered")]


def test_glsl_lut_matches_numpy(served, answers):
    """The GLSL lookup (skin_glsl.js skinLutTaps / skinLutRow) at sample points against the numpy twin
    (core.lut.Lut.sample) on the exported LUT file's own values: equal to float32 rounding (the four-tap
    bilinear of values <= 1 in float32: a few ulps of 1, 6e-8 each; 1e-6 allowed).  An 8-bit texture path
    would be 2e-3 off, a half-float one 5e-4."""
    from skin_shading.core.lut import Lut

    _, data, axes, values = _lut_inputs(served)
    glsl = _floats(answers["lut"][0]["values"], (len(values), 4))[:, :3]
    want = Lut(data=data, axes=axes).sample(values[:, 0].astype(np.float64), values[:, 1].astype(np.float64))
    error = np.abs(glsl - want).max()
    print("GLSL LUT vs numpy: max", error)
    assert error <= 1e-6, error


def test_glsl_lut_read_by_the_sampler_matches_numpy(served, answers):
    """The lookup the material uses where the device filters float32 textures (OES_texture_float_linear,
    which SwiftShader has): one filtered fetch (skin_glsl.js skinLutFiltered) instead of four taps, against
    the same numpy twin.  Its only difference is the sampler's sub-texel weights: with b bits a weight is
    off by up to 2^-b, which moves a bilinear value by up to 2^-b x (the table's largest step between
    neighbouring texels across + along its rows).  b = 8: Direct3D 11's required sub-texel precision, what
    desktop GPUs filter with (OpenGL ES leaves it open, Vulkan asks for 4 bits and up); plus 1e-6 of float32
    rounding as the taps'.  The table's steps are the exported file's (np.diff), not the code's."""
    from skin_shading.core.lut import Lut

    _, data, axes, values = _lut_inputs(served)
    answer = answers["lut"][1]
    assert answer["floatLinear"], "this browser cannot filter float32 textures: the material reads the LUT by taps"
    glsl = _floats(answer["values"], (len(values), 4))[:, :3]
    want = Lut(data=data, axes=axes).sample(values[:, 0].astype(np.float64), values[:, 1].astype(np.float64))
    steps = float(np.abs(np.diff(data, axis=1)).max() + np.abs(np.diff(data, axis=0)).max())
    bound = 2.0 ** -8 * steps + 1e-6
    error = float(np.abs(glsl - want).max())
    print("GLSL LUT by the sampler vs numpy: max", error, "bound", bound, "(steps", steps, ")")
    assert error <= bound, (error, bound)


def _twin_inputs():
    rng = np.random.default_rng(5)
    n = 400
    cos_v, cos_l = rng.uniform(0.05, 1.0, n), rng.uniform(0.05, 1.0, n)
    azimuth, roughness = rng.uniform(0.0, 2 * np.pi, n), rng.uniform(0.2, 1.0, n)
    view = np.stack([np.sqrt(1 - cos_v ** 2), np.zeros(n), cos_v], -1).astype(np.float32)
    sin_l = np.sqrt(1 - cos_l ** 2)
    light = np.stack([sin_l * np.cos(azimuth), sin_l * np.sin(azimuth), cos_l], -1).astype(np.float32)
    spec_in = np.concatenate([light, roughness[:, None].astype(np.float32)], -1)
    spec_extra = np.concatenate([view, np.zeros((n, 1), np.float32)], -1)
    wrap_in = np.stack([rng.uniform(-1, 1, n), rng.uniform(0, 1, n), rng.uniform(0, 1, n), np.zeros(n)], -1).astype(np.float32)
    # (code, albedo rgb) and the Scatter Scale: codes of 0-12 mm and a few of no hit, albedos beyond the
    # model's fitted 0.5-0.9 both ways (clamped), Scatter Scales 0.5-3.
    thick_in = np.zeros((n, 4), dtype=np.float32)
    thick_in[:, 0] = np.exp(-rng.uniform(0.0, 12.0, n) / 4.0)
    thick_in[::17, 0] = 0.0
    thick_in[:, 1:] = rng.uniform(0.3, 1.0, (n, 3))
    thick_extra = np.zeros((n, 4), dtype=np.float32)
    thick_extra[:, 0] = rng.uniform(0.5, 3.0, n)
    return spec_in, spec_extra, wrap_in, thick_in, thick_extra


def _twin_jobs():
    from skin_shading.blender.gltf import transmission_extras

    spec_in, spec_extra, wrap_in, thick_in, thick_extra = _twin_inputs()
    return [{"call": "probe", "args": {"mode": "specular", "values": spec_in.ravel().tolist(),
                                       "extra": spec_extra.ravel().tolist()}},
            {"call": "probe", "args": {"mode": "wrap", "values": wrap_in.ravel().tolist()}},
            {"call": "probe", "args": {"mode": "transmittance", "values": thick_in.ravel().tolist(),
                                       "extra": thick_extra.ravel().tolist(), "transmission": transmission_extras(),
                                       "meanDistanceMm": [float(m) for m in DEON_SKIN.mean_distance_mm()]}}]


def test_glsl_specular_wrap_and_transmittance_match_numpy(answers):
    """The physical specular per light and the uniform world's reflection (core.shading.physical_specular,
    world_specular), Algorithm 1 (core.shading.wrap_lighting) and the transmittance (core.transmission)
    at sample points, float32 against float64.  GGX's denominator N.H^2 (a^2 - 1) + 1 falls to a^2 at the
    peak, so float32's rounding of N.H^2 (6e-8) is amplified by 1 / a^2 and squared: at roughness >= 0.2
    (a^2 >= 1.6e-3; skin's lobes are at 0.34 and up) that is <= 2 x 6e-8 / 1.6e-3 = 7.5e-5 relative,
    2e-4 allowed; wrap is a few float32 ulps; the transmittance's pow(c, y) = exp2(y log2 c) carries
    log2's error times |y| (here up to ~80: 12 mm over blue's 0.3 mm diffusion length at Scatter Scale
    0.5), which SwiftShader keeps at 1.6e-4 relative (measured), inside the same bound.

    The light and view directions are made here in float64 and given to the page rounded to float32:
    built in GLSL from angles, SwiftShader's cos and sin (1.9e-4 absolute off, measured) moved the half
    vector enough for Schlick's (1 - V.H)^5 at V.H 0.15 to differ by 3.1e-3 relative from numpy."""
    from skin_shading.core import shading, transmission

    spec_in, spec_extra, wrap_in, thick_in, thick_extra = _twin_inputs()
    n = len(spec_in)
    spec, wrap, thick = (_floats(r["values"], (n, 4)) for r in answers["twins"])
    v, l_dir, rough = (spec_extra[:, :3].astype(np.float64), spec_in[:, :3].astype(np.float64),
                       spec_in[:, 3].astype(np.float64))
    normal = (0.0, 0.0, 1.0)
    want_spec = np.array([shading.physical_specular(normal, v[i], l_dir[i], roughness=rough[i]) for i in range(n)])
    want_world = np.array([shading.world_specular(normal, v[i], (1.0, 1.0, 1.0), roughness=rough[i])[0]
                           for i in range(n)])
    w = wrap_in.astype(np.float64)
    want_wrap = []
    for i in range(n):
        parts = shading.wrap_lighting((0, 0, 1), (np.sqrt(1 - w[i, 0] ** 2), 0, w[i, 0]), (0, 0, 1), wrap=w[i, 1],
                                      scatter_width=w[i, 2])
        want_wrap.append(parts["diffuse"] + parts["scatter"] * np.array([0.15, 0.0, 0.0]))
    t_in, t_scale = thick_in.astype(np.float64), thick_extra[:, 0].astype(np.float64)
    want_thick = np.array([transmission.transmittance_from_code(t_in[i, 0], albedo=t_in[i, 1:], scale=t_scale[i])
                           for i in range(n)])
    for name, got, want, inputs in (
            ("per-light specular", spec[:, 0], want_spec, np.concatenate([spec_in, spec_extra[:, :3]], -1)),
            ("world specular", spec[:, 1], want_world, spec_in), ("wrap", wrap[:, :3], np.array(want_wrap), wrap_in),
            ("transmittance", thick[:, :3], want_thick, thick_in)):
        relative = np.abs(got - want) / np.maximum(np.abs(want), 1e-3)
        error = float(relative.max())
        worst = int(np.unravel_index(relative.argmax(), relative.shape)[0])
        print(name, "max relative error", error, "at", inputs[worst].tolist(),
              "got", np.ravel(got[worst]).tolist(), "want", np.ravel(want[worst]).tolist())
        assert error <= 2e-4, (name, error)


# -- bad input and schema 2 (issue 26, item 7): edited copies of the same export, no new Blender frames --

def _read_glb(path):
    """(JSON dict, BIN chunk bytes) of a .glb (glTF 2.0 binary: a 12-byte header, a JSON chunk, a BIN chunk)."""
    data = Path(path).read_bytes()
    json_length = int.from_bytes(data[12:16], "little")
    gltf = json.loads(data[20:20 + json_length])
    rest = data[20 + json_length:]
    return gltf, rest[8:8 + int.from_bytes(rest[0:4], "little")] if rest else b""


def _write_glb(path, gltf, binary):
    text = json.dumps(gltf).encode()
    text += b" " * (-len(text) % 4)  # chunks are 4-byte aligned; JSON pads with spaces, BIN with zeros
    binary += b"\0" * (-len(binary) % 4)
    body = (len(text).to_bytes(4, "little") + b"JSON" + text + len(binary).to_bytes(4, "little") + b"BIN\0" + binary)
    Path(path).write_bytes(b"glTF" + (2).to_bytes(4, "little") + (12 + len(body)).to_bytes(4, "little") + body)


def _variant(served, name, edit=None, drop=(), extra_files=()):
    """out/<name>/scene.glb: the export with its skin extras changed by ``edit(extras)``, beside its
    sidecars less the ones named in ``drop`` and plus ``extra_files`` (names in out/).  Returns its URL path."""
    out = served["out"]
    folder = out / name
    folder.mkdir()
    gltf, binary = _read_glb(out / "scene.glb")
    for material in gltf["materials"]:
        extras = material.get("extras", {}).get("skin_shading")
        if extras is not None and edit is not None:
            edit(material, extras)
    _write_glb(folder / "scene.glb", gltf, binary)
    for file_name in [*served["scene"]["files"], *extra_files]:
        if file_name not in drop:
            (folder / file_name).symlink_to(out / file_name)
    return f"/out/{name}/scene.glb"


def _thickness_entry(uri, encoding, code_mm):
    return {"uri": uri, "encoding": encoding, "code_mm": code_mm, "no_hit_mm": 100.0, "uv_map": "UVMap",
            "texCoord": 0, "channels": "R", "material_uses": "texture"}


_BAD_INPUT_NAMES = ("missing_frame", "wrap_frame", "thickness_mm", "thickness_code", "thickness_off", "plain", "v3",
                    "missing")
_THICKNESS_SIDE = 8  # web_scene.py's thickness maps: 8 x 8 texels, probed at their centres


def _bad_input_jobs(served):
    """The viewer page on three broken copies of the export (no skin extras, schema 3, two sidecars deleted),
    the check page's frame of the copy without its LUT beside the complete file's wrap-lit frame, and the
    thickness path of two schema 2 copies (one per encoding)."""
    from skin_shading.blender.gltf import transmission_extras

    lut, red = _lut_and_red(served)

    def no_extras(material, extras):
        del material["extras"]["skin_shading"]

    def version_3(material, extras):
        extras["version"] = 3

    def thickness_off(material, extras):  # the EEVEE material's plan turned its transmission off
        extras["thickness"] = {**_thickness_entry("thickness_mm.exr", "mm", None), "material_uses": "none"}

    def thickness(file_name, encoding, code_mm):
        def edit(material, extras):
            extras["thickness"] = _thickness_entry(file_name, encoding, code_mm)
            extras["transmission"] = transmission_extras()  # as the export writes it with a thickness map
        return edit

    urls = {"plain": _variant(served, "plain", no_extras), "v3": _variant(served, "v3", version_3),
            "missing": _variant(served, "missing", drop=(lut, red)),
            "mm": _variant(served, "mm", thickness("thickness_mm.exr", "mm", None), extra_files=["thickness_mm.exr"]),
            "code": _variant(served, "code", thickness("thickness_code.png", "exp(-d/4mm)", 4.0),
                             extra_files=["thickness_code.png"]),
            "off": _variant(served, "off", thickness_off, extra_files=["thickness_mm.exr"])}
    side = _THICKNESS_SIDE
    u, v = np.meshgrid((np.arange(side) + 0.5) / side, (np.arange(side) + 0.5) / side)
    uv = np.zeros((side * side, 4), dtype=np.float32)
    uv[:, 0], uv[:, 1] = u.ravel(), v.ravel()
    jobs = [_case(served, "diffuse", model=urls["missing"]), _case(served, "diffuse", look="WRAP"),
            {"call": "probe", "args": {"mode": "thickness", "model": urls["mm"], "values": uv.ravel().tolist()}},
            {"call": "probe", "args": {"mode": "thickness", "model": urls["code"], "values": uv.ravel().tolist()}},
            {"call": "probe", "args": {"mode": "thickness", "model": urls["off"], "values": uv.ravel().tolist()}},
            {"visit": f"viewer.html?model={urls['plain']}"}, {"visit": f"viewer.html?model={urls['v3']}"},
            {"visit": f"viewer.html?model={urls['missing']}"}]
    return jobs


def _lut_and_red(served):
    files = served["scene"]["files"]
    return (next(f for f in files if f.endswith("_lut.png") and "shadow" not in f),
            next(f for f in files if f.endswith("_normal_red.png")))


@pytest.fixture(scope="module")
def bad_input(served, answers):
    lut, red = _lut_and_red(served)
    return {**dict(zip(_BAD_INPUT_NAMES, answers["bad_input"])), "lut": lut, "red": red, "side": _THICKNESS_SIDE}


def test_a_file_without_skin_extras_is_plain_pbr_with_a_note(bad_input):
    """No extras.skin_shading: the viewer shows the loader's own PBR material on every mesh, renders, and
    says why on the page."""
    state = bad_input["plain"]
    print("no extras:", state)
    assert state["opened"] and state["frames"] > 0, state
    # three's GLTFLoader gives MeshPhysicalMaterial where the file has KHR_materials_specular / _ior (ours does)
    assert {m["type"] for m in state["materials"]} <= {"MeshStandardMaterial", "MeshPhysicalMaterial"}, state["materials"]
    assert "has no extras.skin_shading" in state["shown"] and "plain PBR" in state["shown"], state["shown"]


def test_a_newer_schema_is_refused_with_a_message(bad_input):
    """extras.skin_shading version 3: not read as if it were 2; the page says which versions it reads."""
    state = bad_input["v3"]
    print("schema 3:", state["shown"])
    assert not state["opened"], state
    assert "version 3 is not one this viewer reads (1, 2): update the viewer" in state["shown"], state["shown"]


def test_a_missing_sidecar_is_named_and_the_material_falls_back(bad_input, rendered):
    """The LUT and the red softened normal map deleted: the page names both files, and the material falls
    back to what it has: wrap lighting (Algorithm 1), the same frame as the complete file's with the look
    set to wrap.  Equal to float32 rounding (the two programs differ in their defines only: 1e-6 of a
    radiance <= 1 allowed); the complete file's pre-integrated frame differs from it by far more."""
    shown = bad_input["missing"]["shown"]
    print("missing sidecars:", shown)
    assert bad_input["missing"]["opened"], bad_input["missing"]
    for file_name in (bad_input["lut"], bad_input["red"]):
        assert f"missing sidecar {file_name}" in shown, (file_name, shown)
    assert "wrap lighting (Algorithm 1) instead" in shown, shown
    missing, missing_mask = _frame(bad_input["missing_frame"])
    wrap, mask = _frame(bad_input["wrap_frame"])
    assert np.array_equal(missing_mask, mask) and mask.sum() > 4000
    fallback = float(np.abs(missing - wrap)[mask].max())
    against_full = float(np.abs(rendered["frames"]["diffuse"][0] - wrap)[mask].max())
    print("fallback vs wrap: max", fallback, "pre-integrated vs wrap: max", against_full)
    assert fallback <= 1e-6, fallback
    assert against_full > 10 * LEVEL  # the two looks differ where the comparison looks


def test_schema_2_thickness_is_read_and_decoded_in_both_encodings(bad_input, served):
    """A schema 2 thickness sidecar in each encoding, named in the extras as the export names it: "mm"
    (float EXR, the texel in mm, 100 = no hit) and "exp(-d/4mm)" (16-bit PNG, c = exp(-d / 4 mm), 0 = no
    hit).  At each texel's centre, through the material's own texture, decode and profile (check.js probe
    "thickness", the shader's skinMap, skinThicknessMm, skinTransmittance), against numpy on the file's
    own values (OpenImageIO read them back): the thickness, and core.transmission's transmittance.

    Bounds: the "mm" texels are float32 and only fetched (1e-6 mm allowed); the code's -4 mm ln c in
    float32 is off by GLSL ES 3.00's bound for highp log (3 ulp, 2^-21 absolute in [0.5, 2]) times 4 mm,
    under 4e-6 mm: 1e-5 mm allowed.  The transmittance: float32 against float64, 2e-4 relative as above.
    And the two files decode to the same designed thicknesses (web_scene.py), within the 16-bit code's
    rounding: 4 mm x (0.5 / 65535) / c."""
    from skin_shading.core import transmission

    side = bad_input["side"]
    designed = None
    for name, encoding_decode in (("thickness_mm", [0.0, 0.0, 100.0]), ("thickness_code", [1.0, 4.0, 100.0])):
        result = bad_input[name]
        assert result["defined"], result  # the material reads the map
        # ... with the model the export describes (extras.transmission) and d'Eon's mean distances
        assert np.allclose(result["meanDistanceMm"], DEON_SKIN.mean_distance_mm(), rtol=1e-6), result
        assert np.allclose(result["model"][:3], [4.0, 0.5, 0.9]), result["model"]
        assert np.allclose(result["decode"], encoding_decode), result["decode"]
        assert not [n for n in result["notes"] if "thickness" in n], result["notes"]
        got = _floats(result["values"], (side * side, 4)).astype(np.float64)
        # The file's rows are bottom first; glTF's v = 0 is the image's top row.
        texels = np.load(served["out"] / f"{name}.npy")[::-1, :, 0].astype(np.float64).ravel()
        if name == "thickness_mm":
            want_mm, allowed = texels, 1e-6
        else:
            with np.errstate(divide="ignore"):
                want_mm = np.where(texels > 0.0, -4.0 * np.log(np.maximum(texels, 1e-30)), 100.0)
            allowed = 1e-5
        mm_error = float(np.abs(got[:, 3] - want_mm).max())
        want_t = transmission.transmittance(want_mm)  # at the model's default albedo, 0.8, as the probe
        t_error = float((np.abs(got[:, :3] - want_t) / np.maximum(np.abs(want_t), 1e-3)).max())
        print(name, "thickness max |d| mm", mm_error, "transmittance max relative", t_error)
        assert mm_error <= allowed, (name, mm_error)
        assert t_error <= 2e-4, (name, t_error)
        if designed is None:
            designed = got[:, 3]
        else:
            code = np.exp(-designed / 4.0)
            rounding = np.where(designed >= 100.0, 0.0, 4.0 * (0.5 / 65535.0) / code) + 1e-5
            assert np.all(np.abs(got[:, 3] - designed) <= rounding), np.abs(got[:, 3] - designed).max()
    assert designed.max() == 100.0 and (designed == 100.0).sum() == 2  # the two texels without a hit
    # "material_uses": "none" (the EEVEE material does not simulate transmission): neither does the viewer.
    off = bad_input["thickness_off"]
    assert not off["defined"], {key: value for key, value in off.items() if key != "values"}
    assert np.allclose(np.sort(designed)[:62], np.linspace(0.0, 12.0, 64)[:62], atol=1e-6)
