"""The demo as a user runs the product: import, bake, apply, render every look, close-ups, a sheet.

    python -m skin_shading demo [--subject auto|head|suzanne] [--out renders] [--quick]

1. The subject (the scanned head of ../shared/assets when present, else Suzanne) is baked with the
   shipped bake code: curvature and the three softened normal maps.
2. Looks, with the same soft key light (a 2 mm penumbra across the nose's shadow on the cheek, 4 shadow
   rays: the plan turns the shadow-edge scattering on), world and textures: the paper's Fig. 2 (texture only: Lambert and
   the paper's specular, Algorithm 1 with nothing wrapped), Fig. 3 (wrap lighting, Algorithm 1), Fig. 4 (pre-integrated
   with the baked curvature and normals, Algorithm 2), what a user would pick instead (EEVEE's
   Principled subsurface at the profile's radius; Cycles Random Walk (Skin), few samples and
   Blender's denoiser), each as the whole subject and as close-ups at 0.2-0.3 mm a pixel (the nose and
   its cast shadow, an ear, the lips), where the millimetre-scale scattering shows.
3. The paper's Fig. 5 idea: three copies in one scene lit by a studio HDRI and the key light, at
   three distances; the effects plan picks wrap lighting for the far one.
4. Frames, one labelled contact sheet (``<subject>_sheet.png``) and a table: look, frame time, and how
   much each look differs from texture only in the close-ups (sRGB levels, red).
5. The bake includes the thickness map: a back-lit frame (the key light moved behind the head), the whole
   subject and the ear's close-up, with the plan's transmission (on: lit from behind, thin parts) and
   the same forced off, so the ears' red shows (``<subject>_backlit.png``, a row of the sheet).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from skin_shading.blender import bake, render
from skin_shading.blender.material import apply_skin_material, plan_for

from . import demo_scene, references
from .demo_scene import BACK_LIGHT_DIRECTION, HEAD_CLOSE_UPS, CloseUp

LOOKS = ("texture", "wrap", "pre_integrated", "eevee_subsurface", "cycles")
TITLES = {
    "texture": "Fig. 2  texture only (Lambert and the paper's specular)",
    "wrap": "Fig. 3  wrap lighting (Algorithm 1)",
    "pre_integrated": "Fig. 4  pre-integrated, baked curvature and normals (Algorithm 2)",
    "eevee_subsurface": "EEVEE Principled subsurface (the profile's radius)",
    "cycles": "Cycles Random Walk (Skin)",
}


#: The head's albedo and normal map are 1024^2: about 0.54 mm a texel on the face (the UV layout's
#: median texel, measured from the mesh and its UVs).
HEAD_TEXEL_MM = 0.54
#: The key light is soft: a sun of this angular diameter (radians) casts a 2.0 mm penumbra (10-90 %, the light's
#: fractional visibility) across the nose's shadow on the scanned head's cheek, EEVEE's own 2.1 mm there at 4
#: shadow rays (docs/texture_truth.md, "A soft key light": the study's calibration, 5.676 degrees, same light
#: direction).
KEY_LIGHT_ANGLE = math.radians(5.7)
#: EEVEE's shadow rays a sample for the key light's soft shadow: at 3 or more each sample's shadow takes values
#: the penumbra LUT moves (core.effects.SOFT_SHADOW_RAYS), so the plan turns the shadow-edge scattering on.
KEY_SHADOW_RAYS = 4
#: The skin material's Penumbra Width (mm) for that edge: a smoothstep as wide as EEVEE's 10-90 % penumbra
#: there over 0.6084 (texture_truth_head.SMOOTHSTEP_10_90).
KEY_PENUMBRA_MM = 3.4
#: The back light's strength (the key light's is 3): a rim light is the brightest light of a back-lit shot;
#: at 10 (radiance 3.2) a 4 mm ear's red is T(4 mm) 0.033 x 3.2 x E (0.7) x albedo (0.6) = 0.044 linear,
#: 0.23 in sRGB.
BACK_LIGHT_STRENGTH = 10.0


def _close_ups_for(obj, kind, mm_per_unit):
    if kind == "head":
        return HEAD_CLOSE_UPS
    # Any other mesh: its front-most point, its widest point and a point below the front, in object space.
    v = np.array([tuple(x.co) for x in obj.data.vertices])
    front = v[np.argmin(v[:, 1])]
    side = v[np.argmax(v[:, 0])]
    size = float(np.ptp(v, axis=0).max())
    width_mm = 0.35 * size * mm_per_unit
    return (CloseUp("front", tuple(front), (0.0, -1.0, 0.0), width_mm),
            CloseUp("side", tuple(side), (1.0, 0.0, 0.0), width_mm),
            CloseUp("below the front", tuple(front - (0.0, 0.0, 0.25 * size)), (0.0, -1.0, 0.0), width_mm))


def _plain_source(name, size=256):
    """A Principled material with a skin colour and a tangent-space normal map of fine bumps (pores at
    about 1/40 of the UV square), for subjects that bring no textures of their own."""
    u = (np.arange(size) + 0.5) / size * 2.0 * np.pi
    uu, vv = np.meshgrid(u, u)
    # Height h = 0.02 (sin 40u + sin 40v) / 40-ish slopes: normals tilted by up to about 0.3 rad.
    dx = 0.3 * np.cos(40.0 * uu) * np.cos(7.0 * vv)
    dy = 0.3 * np.cos(40.0 * vv) * np.cos(7.0 * uu)
    normal = np.dstack([-dx, -dy, np.ones_like(dx)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    image = bpy.data.images.new(f"{name} normal", size, size, alpha=False, float_buffer=False)
    image.colorspace_settings.is_data = True
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = normal * 0.5 + 0.5
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    return references.principled_material(name, (0.8, 0.56, 0.47), image)


def _camera(scene, name, target, towards, ortho_scale, distance=12.0):
    data = bpy.data.cameras.new(name)
    data.type = "ORTHO"
    data.ortho_scale = ortho_scale
    data.clip_end = 100.0
    camera = bpy.data.objects.new(name, data)
    scene.collection.objects.link(camera)
    direction = Vector(towards).normalized()
    camera.location = Vector(target) + distance * direction
    camera.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
    return camera


def _source_copy(source, name, subsurface: float, radius_units=None):
    material = source.copy()
    material.name = name
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Subsurface Weight"].default_value = subsurface
    if radius_units is not None:
        bsdf.inputs["Subsurface Radius"].default_value = tuple(radius_units)
        bsdf.inputs["Subsurface Scale"].default_value = 1.0
        bsdf.subsurface_method = "RANDOM_WALK_SKIN"
    return material


def _skin(obj, source, model, scene, sun, curvature):
    obj.material_slots[0].material = source.copy()
    result = apply_skin_material(obj, model, scene=scene, light=sun, curvature_per_mm=curvature, specular="PAPER")
    result.material.node_tree.nodes["Skin Material"].inputs["Penumbra Width"].default_value = KEY_PENUMBRA_MM
    return result


def _render_look(scene, engine, cycles_samples):
    if engine == "CYCLES":
        scene.render.engine = "CYCLES"
        scene.cycles.samples = cycles_samples
        scene.cycles.device = "CPU"
        scene.cycles.use_denoising = True
        scene.cycles.use_adaptive_sampling = False
    else:
        scene.render.engine = render.eevee_engine_id()
    start = time.perf_counter()
    pixels = render.render_pixels(scene)
    return pixels, time.perf_counter() - start


def srgb_levels(pixels) -> np.ndarray:
    """Linear RGB -> sRGB in 0-255 levels (float)."""
    rgb = np.clip(np.asarray(pixels, dtype=np.float64)[..., :3], 0.0, 1.0)
    return 255.0 * np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)


def difference(a, b, mask) -> tuple[float, float]:
    """Mean and 99th percentile of |a - b| in red, sRGB levels, over ``mask``."""
    delta = np.abs(srgb_levels(a)[..., 0] - srgb_levels(b)[..., 0])[mask]
    return (float(delta.mean()), float(np.percentile(delta, 99))) if delta.size else (0.0, 0.0)


def _fig5(scene, head, skin_source, curvature, size, samples, kind):
    """Three copies at three distances under a studio HDRI and the key light: the plan decides each look."""
    world = bpy.data.worlds.new("Demo Studio")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    tree = world.node_tree
    background = next(n for n in tree.nodes if n.type == "BACKGROUND")
    environment = tree.nodes.new("ShaderNodeTexEnvironment")
    environment.image = bpy.data.images.load(bpy.utils.system_resource("DATAFILES", path="studiolights/world/studio.exr"),
                                             check_existing=True)
    tree.links.new(environment.outputs["Color"], background.inputs["Color"])
    background.inputs["Strength"].default_value = 0.6
    scene.world = world
    depth = float(np.ptp([(head.matrix_world @ Vector(c)).y for c in head.bound_box]))
    # Distances in head depths from the camera: near (pre-integrated), middle, far (small on screen: wrap).
    placements = ((-0.9, 1.5), (0.9, 4.0), (4.5, 16.0))
    copies = []
    for index, (x, distance) in enumerate(placements):
        ob = head if index == 0 else head.copy()
        if index:
            scene.collection.objects.link(ob)
        ob.location = (x * depth, distance * depth, 0.0)
        copies.append(ob)
    data = bpy.data.cameras.new("Fig 5 Camera")
    data.lens = 50.0
    data.clip_end = 1000.0
    camera = bpy.data.objects.new("Fig 5 Camera", data)
    scene.collection.objects.link(camera)
    camera.location = (0.3 * depth, -3.2 * depth, 0.1 * depth)
    camera.rotation_euler = (math.pi / 2, 0.0, 0.0)
    scene.camera = camera
    plans = []
    for index, ob in enumerate(copies):
        ob.material_slots[0].link = "OBJECT"  # the copies share the mesh, not the material
        ob.material_slots[0].material = skin_source.copy()
        ob.material_slots[0].material.name = f"{kind} {index + 1} Skin Source"
        bpy.context.view_layer.update()
        result = apply_skin_material(ob, None, scene=scene, curvature_per_mm=curvature, specular="PAPER")
        plans.append((ob.name, result.plan))
    scene.render.resolution_x, scene.render.resolution_y = int(size * 1.5), size
    scene.render.film_transparent = False  # the HDRI is the backdrop
    scene.eevee.taa_render_samples = samples
    pixels, seconds = _render_look(scene, "EEVEE", 0)
    return pixels, seconds, plans


def run(subject="auto", out=Path("renders"), *, quick=False, size=None, crop=None, samples=None, bake_size=None,
        cycles_samples=None, fig5=True) -> dict:
    """The whole demo; returns what it wrote and measured (see ``main``)."""
    kind = subject
    if kind == "auto":
        kind = "head" if (demo_scene.assets_dir() / "LeePerrySmith.glb").is_file() else "suzanne"
    size = size or (96 if quick else 384)
    crop = crop or (64 if quick else 256)
    samples = samples or (1 if quick else 4)
    bake_size = bake_size or (128 if quick else 512)
    cycles_samples = cycles_samples or (2 if quick else 16)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    start = time.perf_counter()
    scene, objects, sun = demo_scene.build_scene([kind], size, samples)
    # A soft key light, so that shadow edges have a penumbra for the shadow-edge scattering to act on.
    sun.data.angle = KEY_LIGHT_ANGLE
    scene.eevee.shadow_ray_count = KEY_SHADOW_RAYS
    # Transparent film: alpha tells the subject's pixels from the background's (the differences are
    # measured over those); frames are saved and shown over the world's colour.
    scene.render.film_transparent = True
    obj, curvature = objects[0]
    mm_per_unit = demo_scene.HEAD_MM_PER_UNIT if kind == "head" else 20.0
    scene.unit_settings.scale_length = mm_per_unit / 1000.0  # the bake and the material read mm from it
    if not obj.material_slots or obj.material_slots[0].material is None:
        obj.data.materials.clear()
        obj.data.materials.append(_plain_source(f"{kind} source"))
    source = obj.material_slots[0].material
    source.name = f"{kind} source"
    timings["set-up"] = time.perf_counter() - start

    start = time.perf_counter()
    baked = bake.bake(obj, bake.BakeSettings(size=bake_size, mm_per_unit=mm_per_unit,
                                             maps=("curvature", "normals", "thickness")), scene)
    timings["bake"] = time.perf_counter() - start

    from skin_shading.core.profile import DEON_SKIN

    radius_units = [float(r) / mm_per_unit for r in DEON_SKIN.mean_distance_mm()]
    materials = {"eevee_subsurface": _source_copy(source, f"{kind} subsurface", 1.0, radius_units)}
    pre = _skin(obj, source, "PRE_INTEGRATED", scene, sun, curvature)
    materials["pre_integrated"] = materials["cycles"] = pre.material
    for look, (wrap_amount, width) in (("wrap", (0.5, 0.3)), ("texture", (0.0, 0.0))):
        # Texture only is Algorithm 1 with nothing wrapped: Lambert and the same specular as the other
        # looks, so that what differs from it is the scattering alone.
        materials[look] = _skin(obj, source, "WRAP", scene, sun, curvature).material
        group = materials[look].node_tree.nodes["Skin Material"]
        group.inputs["Wrap"].default_value, group.inputs["Scatter Width"].default_value = wrap_amount, width

    main_camera = scene.camera
    if kind == "head":  # the head and neck, not the shoulders of the bust: 0.64 mm a pixel at 384
        main_camera.location.x, main_camera.location.z = 0.0, 1.1
        main_camera.data.ortho_scale = 5.4
    close_ups = _close_ups_for(obj, kind, mm_per_unit)
    cameras = [_camera(scene, f"Close-up {c.name}", obj.matrix_world @ Vector(c.centre), c.towards_camera,
                       c.width_mm / mm_per_unit) for c in close_ups]
    frames, crops, seconds = {}, {}, {}
    start = time.perf_counter()
    for look in LOOKS:
        obj.material_slots[0].material = materials[look]
        engine = "CYCLES" if look == "cycles" else "EEVEE"
        crops[look] = []
        scene.render.resolution_x = scene.render.resolution_y = crop
        for camera in cameras:  # first: EEVEE compiles the look's shaders here, not in the timed frame
            scene.camera = camera
            crops[look].append(_render_look(scene, engine, cycles_samples)[0])
        scene.camera = main_camera
        scene.render.resolution_x = scene.render.resolution_y = size
        frames[look], seconds[look] = _render_look(scene, engine, cycles_samples)
    scene.render.engine = render.eevee_engine_id()
    timings["looks and close-ups"] = time.perf_counter() - start
    plan = pre.plan
    start = time.perf_counter()
    backlit = _backlit(scene, obj, materials["pre_integrated"], sun, curvature, main_camera, cameras[1], size, crop,
                       ears=kind == "head")
    timings["back light"] = time.perf_counter() - start

    written = []
    for look in LOOKS:
        path = out / f"{kind}_{look}.png"
        render.save_png(over_world(frames[look]), path)
        written.append(path)
        for close_up, pixels in zip(close_ups, crops[look]):
            path = out / f"{kind}_{look}_{close_up.name.split()[0]}.png"
            render.save_png(over_world(pixels), path)
            written.append(path)

    for state in ("on", "off"):
        for view, pixels in zip(("", "_" + close_ups[1].name.split()[0]), backlit[state]):
            path = out / f"{kind}_backlit{'' if state == 'on' else '_off'}{view}.png"
            render.save_png(over_world(pixels), path)
            written.append(path)

    # Over the subject's pixels in each close-up (fully covered in the texture-only frame).
    differences = {look: [difference(crops[look][i], crops["texture"][i], crops["texture"][i][..., 3] > 0.999)
                          for i in range(len(close_ups))] for look in LOOKS}

    fig5_result = None
    if fig5:
        start = time.perf_counter()
        scene.eevee.taa_render_samples = samples
        pixels, fig5_seconds, plans = _fig5(scene, obj, source, curvature, size, samples, kind)
        path = out / f"{kind}_fig5.png"
        render.save_png(over_world(pixels), path)
        written.append(path)
        fig5_result = {"pixels": pixels, "seconds": fig5_seconds, "plans": plans, "path": path}
        timings["fig5"] = time.perf_counter() - start

    mm_per_pixel = {
        "whole": float(main_camera.data.ortho_scale) * mm_per_unit / size,
        "close_ups": [c.width_mm / crop for c in close_ups],
    }
    sheet = out / f"{kind}_sheet.png"
    write_sheet(sheet, kind, frames, crops, seconds, close_ups, mm_per_pixel, differences, fig5_result,
                cycles_samples, texel_mm=HEAD_TEXEL_MM if kind == "head" else None, backlit=backlit)
    written.append(sheet)
    return {"subject": kind, "plan": plan, "baked": baked, "seconds": seconds, "frames": frames, "differences": differences,
            "close_ups": close_ups, "written": written, "timings": timings, "fig5": fig5_result,
            "mm_per_pixel": mm_per_pixel, "cycles_samples": cycles_samples, "backlit": backlit}


def _backlit(scene, obj, material, sun, curvature, camera, close_up, size, crop, *, ears=False) -> dict:
    """The pre-integrated look with the key light moved behind the subject (BACK_LIGHT_DIRECTION, at
    BACK_LIGHT_STRENGTH): as the
    plan decides (the transmission on: lit from behind, the baked thickness has thin parts) and with the
    transmission forced off; the whole subject and the ear's close-up each.  The light and the material's
    plan are put back afterwards.  With the scanned head (``ears``), also the ears' mean red (linear) in the whole
    frame, on and off (``transmission_study.ear_mask``: nearest baked texel under 6 mm, away from the
    midline)."""
    kept, strength = sun.rotation_euler.copy(), sun.data.energy
    obj.material_slots[0].material = material
    sun.rotation_euler = BACK_LIGHT_DIRECTION.to_track_quat("Z", "Y").to_euler()
    sun.data.energy = BACK_LIGHT_STRENGTH
    out = {"on": [], "off": []}
    try:
        for state, forced in (("on", None), ("off", False)):
            result = apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, light=sun, curvature_per_mm=curvature,
                                         specular="PAPER", overrides={"transmission": forced})
            out[f"plan {state}"] = result.plan
            for view, resolution in ((camera, size), (close_up, crop)):
                scene.camera = view
                scene.render.resolution_x = scene.render.resolution_y = resolution
                out[state].append(render.render_pixels(scene))
        scene.camera = camera
        scene.render.resolution_x = scene.render.resolution_y = size
        out["ear red"] = None
        if ears:
            from . import transmission_study

            ear = transmission_study.ear_mask(transmission_study.data_frame(scene, obj))
            if ear.any():
                out["ear red"] = tuple(float(out[s][0][..., 0][ear].mean()) for s in ("on", "off"))
            out["ear pixels"] = int(ear.sum())
    finally:
        sun.rotation_euler, sun.data.energy = kept, strength
        apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, light=sun, curvature_per_mm=curvature,
                            specular="PAPER", overrides={"transmission": None})
        scene.camera = camera
        scene.render.resolution_x = scene.render.resolution_y = size
    return out


#: The demo world's colour (``demo_scene.build_scene``'s plain world), behind the transparent film.
WORLD_COLOR = (0.02, 0.02, 0.02)


def over_world(pixels, world=WORLD_COLOR):
    """Premultiplied RGBA over the world's colour: what an opaque film shows."""
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.shape[-1] < 4:
        return pixels
    out = pixels.copy()
    out[..., :3] += (1.0 - pixels[..., 3:4]) * np.asarray(world, dtype=np.float32)
    out[..., 3] = 1.0
    return out


def _display(pixels):
    return np.flipud(srgb_levels(over_world(pixels)) / 255.0)


def write_sheet(path, kind, frames, crops, seconds, close_ups, mm_per_pixel, differences, fig5, cycles_samples,
                texel_mm=None, backlit=None):
    """One labelled PNG: a row per look (the whole subject, then the close-ups), the back-lit frames
    (when given; transmission on and off, whole and ear), Fig. 5 below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = 1 + len(close_ups)
    rows = len(LOOKS) + 1 + (1 if backlit else 0) + (1 if fig5 else 0)
    figure = plt.figure(figsize=(3.4 * columns, 3.3 * rows), dpi=110)
    grid = figure.add_gridspec(rows, columns, hspace=0.4, wspace=0.08)
    for row, look in enumerate(LOOKS):
        title = TITLES[look] + (f", {cycles_samples} samples + denoiser" if look == "cycles" else "")
        images = [frames[look]] + list(crops[look])
        for column, pixels in enumerate(images):
            axis = figure.add_subplot(grid[row, column])
            axis.imshow(_display(pixels), interpolation="nearest")
            axis.set_xticks([])
            axis.set_yticks([])
            if column == 0:
                scale = f", {mm_per_pixel['whole']:.2f} mm/px" if row == 0 else ""
                axis.set_title(f"{title}\n{seconds[look]:.2f} s a frame{scale}", fontsize=7, loc="left")
            else:
                mean, p99 = differences[look][column - 1]
                header = close_ups[column - 1].name
                if row == 0:
                    scale = mm_per_pixel["close_ups"][column - 1]
                    magnified = f", texture x{texel_mm / scale:.1f} magnified" if texel_mm else ""
                    header = f"{header}\n{scale:.2f} mm/px{magnified}"
                    axis.set_title(header, fontsize=7)
                else:
                    axis.set_title(f"vs texture only: red {mean:.2f} mean, {p99:.1f} p99 levels", fontsize=6)
    # Where the scattering shows: |pre-integrated - texture only| in red, sRGB levels.
    row = len(LOOKS)
    for column, (pixels, reference) in enumerate(zip([frames["pre_integrated"]] + list(crops["pre_integrated"]),
                                                     [frames["texture"]] + list(crops["texture"]))):
        axis = figure.add_subplot(grid[row, column])
        delta = np.flipud(np.abs(srgb_levels(pixels)[..., 0] - srgb_levels(reference)[..., 0]))
        shown = axis.imshow(delta, cmap="magma", vmin=0.0, vmax=20.0, interpolation="nearest")
        axis.set_xticks([])
        axis.set_yticks([])
        if column == 0:
            axis.set_title("Fig. 4 - Fig. 2, red (sRGB levels, 0-20):\nwhere the scattering shows", fontsize=7,
                           loc="left")
        elif column == columns - 1:
            figure.colorbar(shown, ax=axis, fraction=0.046, pad=0.02).ax.tick_params(labelsize=6)
    if backlit:
        row = len(LOOKS) + 1
        panels = [(backlit["on"][0], "back light: transmission on (the plan)"),
                  (backlit["off"][0], "back light: transmission forced off"),
                  (backlit["on"][1], f"{close_ups[1].name}, transmission on"),
                  (backlit["off"][1], f"{close_ups[1].name}, transmission off")]
        for column, (pixels, label) in enumerate(panels[:columns]):
            axis = figure.add_subplot(grid[row, column])
            axis.imshow(_display(pixels), interpolation="nearest")
            axis.set_xticks([])
            axis.set_yticks([])
            if column == 0 and backlit.get("ear red"):
                on, off = backlit["ear red"]
                label += f"\nears' mean red {on:.3f} (off {off:.3f}), linear"
            axis.set_title(label, fontsize=7, loc="left" if column == 0 else "center")
    if fig5:
        axis = figure.add_subplot(grid[rows - 1, :])
        axis.imshow(_display(fig5["pixels"]), interpolation="nearest")
        axis.set_xticks([])
        axis.set_yticks([])
        looks = ", ".join(f"{'pre-integrated' if plan['pre_integrated'] else 'wrap'}" for _, plan in fig5["plans"])
        axis.set_title(f"Fig. 5 idea: studio HDRI and key light; near to far the plan picks {looks}; "
                       f"{fig5['seconds']:.2f} s a frame", fontsize=7, loc="left")
    tmp = Path(path).with_name(Path(path).name + ".partial.png")
    figure.savefig(tmp, bbox_inches="tight")
    plt.close(figure)
    tmp.replace(path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m skin_shading demo", description=__doc__.splitlines()[0])
    parser.add_argument("--subject", default="auto", choices=["auto", "head", "suzanne", "sphere"])
    parser.add_argument("--out", type=Path, default=Path("renders"))
    parser.add_argument("--quick", action="store_true", help="tiny frames, few samples: for tests")
    parser.add_argument("--size", type=int, help="whole-subject frame, pixels (default 384; quick 96)")
    parser.add_argument("--crop", type=int, help="close-up frames, pixels (default 256; quick 64)")
    parser.add_argument("--samples", type=int, help="EEVEE samples (default 4; quick 1)")
    parser.add_argument("--cycles-samples", type=int, help="Cycles samples, denoised (default 16; quick 2)")
    parser.add_argument("--bake-size", type=int, help="bake resolution (default 512; quick 128)")
    args = parser.parse_args(argv)
    for name, low, high in (("size", 16, 4096), ("crop", 16, 4096), ("samples", 1, 4096),
                            ("cycles_samples", 1, 4096), ("bake_size", 16, 8192)):
        value = getattr(args, name)
        if value is not None and not low <= value <= high:
            parser.error(f"--{name.replace('_', '-')} must be between {low} and {high}")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as ex:
        parser.error(f"cannot create the output folder {args.out}: {ex}")
    if args.subject == "auto" and not (demo_scene.assets_dir() / "LeePerrySmith.glb").is_file():
        print(f"scanned head not found at {demo_scene.assets_dir()}: rendering Suzanne (set SKIN_SHADING_ASSETS)")
    start = time.perf_counter()
    result = run(args.subject, args.out, quick=args.quick, size=args.size, crop=args.crop, samples=args.samples,
                 bake_size=args.bake_size, cycles_samples=args.cycles_samples)
    total = time.perf_counter() - start
    print("effects plan of the pre-integrated look (what is simulated and why):")
    for line in result["plan"].lines():
        print(f"  {line}")
    backlit = result["backlit"]
    print(f"back light: {backlit['plan on'].effects['transmission'].reason}")
    if backlit.get("ear red"):
        print(f"  the ears' mean red (linear, {backlit['ear pixels']} px): {backlit['ear red'][0]:.4f} with the "
              f"transmission, {backlit['ear red'][1]:.4f} forced off")
    if result["fig5"]:
        print("Fig. 5, the plan of each copy (near to far):")
        for name, plan in result["fig5"]["plans"]:
            print(f"  {name}: {plan.effects['pre_integrated'].reason}")
    names = [c.name for c in result["close_ups"]]
    print(f"\n| look | frame (s) | " + " | ".join(f"{n}: red vs texture, mean / p99 (sRGB levels)" for n in names) + " |")
    print("|---|---|" + "---|" * len(names))
    for look in LOOKS:
        cells = " | ".join(f"{m:.2f} / {p:.1f}" for m, p in result["differences"][look])
        print(f"| {look} | {result['seconds'][look]:.2f} | {cells} |")
    scales = ", ".join(f"{s:.2f}" for s in result["mm_per_pixel"]["close_ups"])
    print(f"\nwhole subject {result['mm_per_pixel']['whole']:.2f} mm a pixel; close-ups {scales} mm a pixel")
    print("times: " + ", ".join(f"{k} {v:.1f} s" for k, v in result["timings"].items()) + f"; total {total:.1f} s")
    for path in result["written"]:
        print(f"  -> {path}")
    return 0
