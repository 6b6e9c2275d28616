"""The texture-space ground truth with the normal map's detail (evaluation.texture_truth and
evaluation.texture_truth_head).

The sphere tests need only numpy: a lat-long UV sphere (one seam, two poles) with a synthetic normal map
of a known bump pattern, against the existing per-vertex surface integrator on an icosphere whose
vertices carry the same analytic detailed normals.  Each check was seen to fail when the code is broken
(tolerances against the measured values, 2026-12-15): the bitangent sign flipped in the decoding (RMSE
0.072), uniform texel areas instead of the UV Jacobian's (0.0065), the diffusion confined to UV islands
cut at the seam (0.0096 within 2 mm of the seam, ``split_seam``, asserted below).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation import texture_truth as tt

REPO = Path(__file__).resolve().parents[1]


def _rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


@pytest.fixture(scope="module")
def sphere():
    """The sphere case at a 128^2 layout (6 mm radius, bumps of 4 mm wavelength) against a level-5 icosphere."""
    return tt.sphere_case(radius_mm=6.0, size=128, ico_level=5)


def test_tangent_normals_round_trip():
    rng = np.random.default_rng(3)
    normal = tt._unit(rng.normal(size=(200, 3)))
    tangent = np.cross(normal, tt._unit(rng.normal(size=(200, 3))))
    tangent *= rng.uniform(0.8, 1.1, (200, 1))  # interpolated tangents are not unit
    sign = np.where(rng.uniform(size=200) < 0.5, -1.0, 1.0)
    detailed = tt._unit(normal + 0.4 * rng.normal(size=(200, 3)))
    detailed[np.einsum("ij,ij->i", detailed, normal) < 0.2] = normal[
        np.einsum("ij,ij->i", detailed, normal) < 0.2
    ]
    encoded = tt.encode_tangent_normals(detailed, normal, tangent, sign)
    assert encoded.min() >= 0.0 and encoded.max() <= 1.0
    np.testing.assert_allclose(
        tt.decode_tangent_normals(encoded, normal, tangent, sign), detailed, atol=1e-12
    )
    # The flat colour (0.5, 0.5, 1) is the smooth normal, whatever the frame.
    flat = tt.decode_tangent_normals(np.tile([0.5, 0.5, 1.0], (200, 1)), normal, tangent, sign)
    np.testing.assert_allclose(flat, normal, atol=1e-12)


def test_texel_areas_sum_to_the_surface():
    mesh = tt.uv_sphere(6.0, 96, 48)
    texels = tt.texels_from_mesh(
        mesh["vertices"],
        mesh["triangles"],
        mesh["corner_uv"],
        mesh["corner_normals"],
        mesh["corner_tangents"],
        mesh["corner_signs"],
        256,
    )
    p = mesh["vertices"][mesh["triangles"]]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    assert texels.area_mm2.sum() == pytest.approx(area, rel=0.01)
    assert np.all(np.abs(np.linalg.norm(texels.position_mm, axis=1) - 6.0) < 0.02)  # on the faceted sphere


def test_sphere_reference_agrees_with_the_surface_integrator(sphere):
    """The texture-space reference (both ways of reading it) against groundtruth.surface_diffusion."""
    c = sphere["compared"]
    effect = _rmse(sphere["vertex"][c], sphere["irradiance"][c, None])
    assert effect > 0.02  # what diffusion changes here: the agreement below is far tighter
    for key, rmse_tol, max_tol in (("texture", 0.0025, 0.03), ("points", 0.0035, 0.035)):
        got = sphere[key]
        assert np.isfinite(got[c]).all(), key
        assert _rmse(got[c], sphere["vertex"][c]) < rmse_tol, key
        assert np.abs(got[c] - sphere["vertex"][c]).max() < max_tol, key


def test_sphere_reference_diffuses_across_the_uv_seam(sphere):
    """Within 2 mm of the seam the agreement holds, and fails when the diffusion stops at the seam."""
    band = sphere["compared"] & sphere["seam"]
    assert band.sum() > 100
    assert _rmse(sphere["points"][band], sphere["vertex"][band]) < 0.004
    assert _rmse(sphere["texture"][band], sphere["vertex"][band]) < 0.004
    split = tt.sphere_case(radius_mm=6.0, size=128, ico_level=5, texel_targets=False, split_seam=True)
    assert _rmse(split["points"][band], split["vertex"][band]) > 0.007


def test_sphere_reference_sees_the_normal_map(sphere):
    """The bump pattern changes the reference by far more than the agreement: the detail is in it."""
    smooth = tt.sphere_case(radius_mm=6.0, size=128, ico_level=5, texel_targets=False, amplitude=0.0)
    c = sphere["compared"]
    assert _rmse(smooth["vertex"][c], sphere["vertex"][c]) > 0.04
    assert _rmse(smooth["points"][c], sphere["points"][c]) > 0.04


def test_sphere_convergence_figures():
    """Half and double the layout against it: the figures exist, and the reference converges."""
    result = tt.sphere_convergence(sizes=(64, 128, 256), reference=128, radius_mm=6.0, ico_level=5)
    rows = {row["size"]: row for row in result["rows"]}
    assert set(rows) == {64, 256} and all(row["reference"] == 128 for row in rows.values())
    for row in rows.values():
        assert np.isfinite(row["compared"]["rmse"]) and np.isfinite(row["compared"]["max"])
    assert rows[256]["compared"]["rmse"] < 0.5 * rows[64]["compared"]["rmse"]
    against = result["against_vertex"]
    assert against[256]["rmse"] < against[128]["rmse"] < against[64]["rmse"]


def test_convergence_rows_and_frame_helpers():
    rng = np.random.default_rng(0)
    ref = rng.uniform(size=(8, 8, 3))
    frames = {128: ref + 0.01, 256: ref, 512: ref - 0.002}
    mask = np.ones((8, 8), dtype=bool)
    rows = tt.convergence_rows(frames, 256, {"head": mask})
    assert [r["size"] for r in rows] == [128, 512]
    assert rows[0]["head"]["rmse"] == pytest.approx(0.01) and rows[1]["head"]["max"] == pytest.approx(0.002)
    assert tt.box_down(np.arange(16.0).reshape(4, 4), 2).tolist() == [[2.5, 4.5], [10.5, 12.5]]


def test_point_diffusion_of_a_constant_is_the_constant():
    mesh = tt.uv_sphere(10.0, 64, 32)
    texels = tt.texels_from_mesh(
        mesh["vertices"],
        mesh["triangles"],
        mesh["corner_uv"],
        mesh["corner_normals"],
        mesh["corner_tangents"],
        mesh["corner_signs"],
        96,
    )
    values = np.stack([np.full(len(texels), 0.7), np.zeros(len(texels))], axis=1)
    out = tt.point_diffusion(texels.position_mm, texels.area_mm2, values)
    np.testing.assert_allclose(out[:, 0], 0.7, atol=1e-9)
    np.testing.assert_allclose(out[:, 1], 0.0, atol=1e-12)
    ext = tt.point_diffusion(
        texels.position_mm,
        texels.area_mm2,
        values,
        target_points=texels.position_mm[:50],
        target_values=values[:50],
    )
    np.testing.assert_allclose(ext[:, 0], 0.7, atol=1e-9)


def _disc_edge_fraction(x_mm, height_mm, angle):
    """The visible fraction of a sun's disc (angular diameter ``angle``) from a point x mm past a straight edge at
    height h, the light straight above: the directions that clear the edge are those whose tilt across it
    exceeds -x / h, and seen from the point the disc projects onto the edge's plane as a disc of radius
    r = h tan(angle / 2) (exact for the cone's rim; within (angle/2)^2 / 3, 0.05 % here, inside it).  The free
    part is a circular segment: F(s) = 1 - (acos s - s sqrt(1 - s^2)) / pi, s = x / r."""
    r = height_mm * math.tan(0.5 * angle)
    s = np.clip(np.asarray(x_mm) / r, -1.0, 1.0)
    return 1.0 - (np.arccos(s) - s * np.sqrt(1.0 - s * s)) / math.pi


def _segment_quantile(level):
    """s with F(s) = level (bisection: F rises monotonically on [-1, 1])."""
    lo, hi = -1.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _disc_edge_fraction(mid, 1.0, 2 * math.atan(1.0)) < level else (lo, mid)
    return 0.5 * (lo + hi)


def test_soft_light_truth_against_a_disc_over_a_straight_edge(bpy_module):
    """The truth's fractional visibility under a sun of angular diameter theta (``soft_ray_visibility``: ray casts
    over the disc, the rim shortcut first) on a plane under a straight edge h above it, against the geometry of
    the disc: pointwise, and the 10-90 % width 2 (s90) h tan(theta / 2) (s90 = 0.687).  Seen to fail with one
    point on the light (a hard edge: 0.50 off next to it, against the bound 0.10) and with Blender's angle (a
    diameter) taken as the half-angle (0.22 off: the penumbra twice as wide)."""
    from mathutils.bvhtree import BVHTree

    from evaluation import texture_truth_head as th

    height, angle, samples = 20.0, math.radians(5.0), 128
    # The occluder: a half-plane at z = h (a 400 mm quad, in mm: 1 mm a Blender unit here), its edge through
    # the origin, turned 30 degrees about z so that it lies in no symmetry of the direction sets; x is the
    # distance past the edge along its normal.
    across = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0)), 0.0])
    along = np.array([-across[1], across[0], 0.0])
    quad = ((-200, -200), (0, -200), (0, 200), (-200, 200))
    corners = [tuple(a * across + b * along + (0, 0, height)) for a, b in quad]
    tree = BVHTree.FromPolygons(corners, [(0, 1, 2, 3)])
    r = height * math.tan(0.5 * angle)
    x = np.linspace(-2.0 * r, 2.0 * r, 321)
    # The rays start at the plane z = 0 (the points are pulled back by the ray offset's push along N + L).
    points = x[:, None] * across[None, :] - th.RAY_OFFSET_MM * np.array([0, 0, 2.0])
    normals = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    light = np.array([0.0, 0.0, 1.0])
    v = th.soft_ray_visibility(tree, points, normals, light, angle, samples, 1.0)
    exact = _disc_edge_fraction(x, height, angle)
    # N stratified directions: an edge crossing the disc can misclassify the points within one spacing
    # r sqrt(pi / N) of its chord, about 2 sqrt(N / pi) of them, each worth 1 / N: at most 2 / sqrt(pi N)
    # (0.10 at 128), plus the rim shortcut's 0.4 %.  (A hard light is 0.5 off next to the edge.)
    bound = 2.0 / math.sqrt(math.pi * samples) + tt.rim_shortcut_error(th.RIM_RAYS)
    assert np.abs(v - exact).max() <= bound
    # The width: each crossing moves by at most bound / the least slope of F over [10 %, 90 %], which is
    # (2 / pi) sqrt(1 - s90^2) / r; twice that for the two ends.
    s90 = _segment_quantile(0.9)
    assert abs(s90 - 0.687) < 1e-3
    expected = 2.0 * s90 * r
    slack = 2.0 * bound / ((2.0 / math.pi) * math.sqrt(1.0 - s90**2) / r)
    measured = tt.width_10_90(x, v)["width"]
    assert abs(measured - expected) <= slack, (measured, expected, slack)
    # The exact profile gives the geometric width to the sampling of x (one step, 0.0125 r).
    assert abs(tt.width_10_90(x, exact)["width"] - expected) < x[1] - x[0]


# --- the bpy side --------------------------------------------------------------------------------------


def _bumpy_image(bpy, width=128, height=64):
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    t = np.stack(
        [0.3 * np.sin(2 * math.pi * 8 * uu), 0.3 * np.sin(2 * math.pi * 4 * vv), np.ones_like(uu)], axis=2
    )
    t /= np.linalg.norm(t, axis=2, keepdims=True)
    rgba = np.ones((height, width, 4), dtype=np.float32)
    rgba[..., :3] = 0.5 * t + 0.5
    image = bpy.data.images.new("tt bumps", width, height, alpha=False, float_buffer=True)
    image.colorspace_settings.is_data = True
    image.pixels.foreach_set(rgba.ravel())
    return image


def test_blender_side_on_a_uv_sphere(fresh_scene, bpy_module):
    """measure() on a Blender UV sphere with a generated normal map: the truth is evaluated at the pixels the
    camera sees (EEVEE's unshadowed Diffuse frame reproduces saturate(N_s.L) there), the floor lies well
    below Lambert's error, and the convergence figures of half and double the layout are produced."""
    bpy = bpy_module
    from skin_shading.blender import render
    from evaluation import demo
    from evaluation import texture_truth_head as th

    scene = fresh_scene
    settings = th.Settings(
        frame=32,
        supersample=2,
        texture=64,
        convergence=(32, 128),
        samples=1,
        subdivide=0,
        bake_size=64,
        lut_size=32,
        repeats=1,
        looks=("lambert", th.LAMBERT_PATH),
    )
    render.configure_eevee(scene, 64, 64, 1, fast=True)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=64, ring_count=32)
    sphere = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    sun = demo.add_key_light(strength=math.pi)
    sun.data.angle = 0.0
    demo.frame_camera(scene, [sphere], margin=1.05)
    bpy.context.view_layer.update()
    result = th.measure(scene, sphere, sun, _bumpy_image(bpy), settings, 20.0, log=lambda *_: None)
    assert result["pipeline_check"]["rmse"] < 0.003
    assert result["pixels"]["head"] > 300 and result["pixels"]["unshadowed"] > 0.9 * result["pixels"]["head"]
    # The floor is the skin material's own Lambert path against the undiffused irradiance: well below
    # that path's error against the diffused truth.
    lambert = result["rows"][th.LAMBERT_PATH]["eevee_head"]["rmse"]
    assert result["floors"]["look"] == th.LAMBERT_PATH
    assert np.isfinite(lambert) and result["floors"]["eevee_head"]["rmse"] < 0.5 * lambert
    assert np.isfinite(result["rows"]["lambert"]["eevee_head"]["rmse"])  # the Diffuse BSDF, rendered too
    rows = {row["size"]: row for row in result["convergence"]}
    assert set(rows) == {32, 128}
    assert all(np.isfinite(r["head"]["rmse"]) and r["reference"] == 64 for r in rows.values())
    text = th.markdown(result, "test")
    assert "| 32 vs 64 |" in text and "| 128 vs 64 |" in text and "floor" in text
    # The report's section on the head is this table with its figures.
    from evaluation import report

    section = "\n".join(report._head_section(result, th))
    assert "| 32 vs 64 |" in section and "![](head_diff_lambert.png)" in section


@pytest.mark.slow
@pytest.mark.assets
def test_head_quick_run(bpy_module, shared_assets, tmp_path):
    """The command on the scanned head, quick settings, a few looks: the table, the floor and the convergence."""
    out = tmp_path / "tt"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "evaluation.texture_truth_head",
            "--quick",
            "--out",
            str(out),
            "--looks",
            "lambert,lambert_skin_material,pre_integrated_baked_normals,eevee_principled_subsurface",
            "--repeats",
            "0",
        ],
        check=False,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO), "SKIN_SHADING_ASSETS": str(shared_assets)},
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = (out / "texture_truth.md").read_text()
    for row in (
        "| lambert |",
        "| pre integrated baked normals |",
        "| eevee principled subsurface |",
        "| lambert skin material |",
        "| *floor: lambert skin material against the undiffused irradiance* |",
        "| 128 vs 256 |",
        "| 512 vs 256 |",
    ):
        assert row in text, row
    assert "nan" not in text.split("Convergence")[0]
    assert (out / "head_diff_lambert.png").stat().st_size > 100
