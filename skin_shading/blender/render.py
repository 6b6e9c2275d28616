"""Headless EEVEE renders that read back exactly what the nodes computed.

Standard view transform, no look, 1 TAA sample by default, 32-bit float EXR:
an Emission material then renders its node values (within a few 1e-4), so a
node group can be checked numerically against numpy.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import bpy
import numpy as np


def eevee_engine_id() -> str:
    """'BLENDER_EEVEE' in Blender 5.0+, 'BLENDER_EEVEE_NEXT' in 4.2-4.5."""
    return "BLENDER_EEVEE" if bpy.app.version >= (5, 0, 0) else "BLENDER_EEVEE_NEXT"


def configure_eevee(scene, width: int, height: int, samples: int = 1, *, fast: bool = True) -> None:
    """Exact, cheap EEVEE settings: Standard view, float EXR output, optional effects off."""
    scene.render.engine = eevee_engine_id()
    scene.render.resolution_x = width
    scene.render.resolution_y = height
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.eevee.taa_render_samples = samples
    view = scene.view_settings
    view.view_transform = "Standard"
    view.look = "None"
    view.exposure = 0.0
    view.gamma = 1.0
    scene.display_settings.display_device = "sRGB"
    scene.render.filter_size = 0.0 if fast else 1.5
    if fast:
        # Only EEVEE Next's own switches: in 4.2 the legacy use_bloom / use_ssr share their flag bits
        # with use_shadows, so setting them turns the shadows off.
        for prop in ("use_raytracing", "use_gtao"):
            if hasattr(scene.eevee, prop):
                setattr(scene.eevee, prop, False)
    if hasattr(scene.eevee, "use_shadows"):
        scene.eevee.use_shadows = True
    settings = scene.render.image_settings
    settings.file_format = "OPEN_EXR"
    settings.color_depth = "32"
    settings.color_mode = "RGBA"


def render_pixels(scene) -> np.ndarray:
    """Render ``scene`` and return float32 RGBA pixels (H, W, 4), row 0 at the bottom."""
    fd, path = tempfile.mkstemp(suffix=".exr", prefix="skin_render_")
    os.close(fd)
    try:
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True, scene=scene.name)
        image = bpy.data.images.load(path, check_existing=False)
        try:
            width, height = image.size
            pixels = np.empty(width * height * 4, dtype=np.float32)
            image.pixels.foreach_get(pixels)
        finally:
            bpy.data.images.remove(image)
    finally:
        os.unlink(path)
    return pixels.reshape(height, width, 4)


def save_png(pixels: np.ndarray, path, *, srgb: bool = True) -> None:
    """Write RGBA float pixels (row 0 at the bottom) as an 8-bit PNG through Blender.

    ``srgb`` encodes linear values for display; the byte buffer is written as is.
    """
    height, width = pixels.shape[:2]
    image = bpy.data.images.new("skin_png_out", width, height, alpha=True, float_buffer=False)
    try:
        rgba = np.clip(np.asarray(pixels, dtype=np.float32), 0.0, 1.0)
        if rgba.shape[2] == 3:
            rgba = np.concatenate([rgba, np.ones(rgba.shape[:2] + (1,), dtype=np.float32)], axis=2)
        if srgb:
            rgb = rgba[..., :3]
            rgba = rgba.copy()
            rgba[..., :3] = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
        image.pixels.foreach_set(rgba.ravel())
        image.filepath_raw = str(path)
        image.file_format = "PNG"
        image.save()
    finally:
        bpy.data.images.remove(image)


def plain_world(scene, color=(0.02, 0.02, 0.02), name="Skin Plain World"):
    """Give ``scene`` a world of one constant colour (through nodes, the same in 4.2 and 5.0)."""
    world = bpy.data.worlds.get(name) or bpy.data.worlds.new(name)
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    tree = world.node_tree
    background = next((n for n in tree.nodes if n.type == "BACKGROUND"), None)
    if background is None:
        background = tree.nodes.new("ShaderNodeBackground")
        output = next((n for n in tree.nodes if n.type == "OUTPUT_WORLD"), None) or tree.nodes.new(
            "ShaderNodeOutputWorld")
        tree.links.new(background.outputs["Background"], output.inputs["Surface"])
    background.inputs["Color"].default_value = (*color[:3], 1.0)
    background.inputs["Strength"].default_value = 1.0
    world.color = color[:3]
    scene.world = world
    return world


def render_passes(scene, names) -> dict:
    """Render ``scene`` and return {pass name: float32 (H, W, C)}, row 0 at the bottom (as
    ``render_pixels``): "Combined" and the view layer's AOVs by name; a name the render lacks is left out.

    Blender 4.x writes the passes into the still's multilayer EXR.  5.x (5.2.4 checked) writes only
    Combined there, and its File Output node in multilayer mode only its first input, so on 5.x a
    compositor File Output node writes one EXR per pass (in a node group of its own; the scene's own
    compositing is restored afterwards)."""
    from .images import expose_openimageio

    expose_openimageio()
    import OpenImageIO as oiio

    def read(path):
        source = oiio.ImageInput.open(path)
        if source is None:
            raise RuntimeError(f"cannot read {path}: {oiio.geterror()}")
        try:
            spec = source.spec()
            return source.read_image(0, 0, 0, spec.nchannels, "float")[::-1], list(spec.channelnames)
        finally:
            source.close()

    folder = tempfile.mkdtemp(prefix="skin_passes_")
    out = {}
    try:
        if hasattr(scene, "compositing_node_group"):
            for name, stem in _write_passes_through_the_compositor(scene, names, folder).items():
                written = [f for f in os.listdir(folder) if f.startswith(stem) and f.endswith(".exr")]
                if len(written) != 1:
                    raise RuntimeError(f"expected one EXR of pass {name} in {folder}, found {written}")
                pixels, _ = read(os.path.join(folder, written[0]))
                out[name] = np.ascontiguousarray(pixels)
        else:
            path = os.path.join(folder, "passes.exr")
            _write_multilayer_still(scene, path)
            pixels, channels = read(path)
            for name in names:
                picked = [i for i, channel in enumerate(channels) if channel.split(".")[-2:-1] == [name]]
                if picked:
                    out[name] = np.ascontiguousarray(pixels[:, :, picked])
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return out


def _write_multilayer_still(scene, path) -> None:
    settings = scene.render.image_settings
    old = settings.file_format
    old_media = getattr(settings, "media_type", None)
    try:
        if old_media is not None:  # 5.0: the multilayer format is a media type
            settings.media_type = "MULTI_LAYER_IMAGE"
        settings.file_format = "OPEN_EXR_MULTILAYER"
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True, scene=scene.name)
    finally:
        if old_media is not None:
            settings.media_type = old_media
        settings.file_format = old


#: Render Layers output types -> File Output item types (5.x).
_FILE_ITEM_TYPES = {"RGBA": "RGBA", "VALUE": "FLOAT", "VECTOR": "VECTOR"}


def _write_passes_through_the_compositor(scene, names, folder) -> dict:
    """Render ``scene`` with a File Output node writing each of ``names`` the render has to a 32-bit
    EXR in ``folder``; returns {name: its file's name stem}."""
    tree = bpy.data.node_groups.new("Skin Passes", "CompositorNodeTree")
    kept_group, kept_compositing = scene.compositing_node_group, scene.render.use_compositing
    kept_device = scene.render.compositor_device
    stems = {}
    try:
        layers = tree.nodes.new("CompositorNodeRLayers")
        layers.scene = scene
        writer = tree.nodes.new("CompositorNodeOutputFile")
        writer.directory = folder
        writer.file_name = "pass_"
        writer.format.media_type = "IMAGE"
        writer.format.file_format = "OPEN_EXR"
        writer.format.color_depth = "32"
        writer.format.color_mode = "RGBA"
        for index, name in enumerate(names):
            socket = layers.outputs.get("Image" if name == "Combined" else name)
            if socket is None or not socket.enabled:
                continue
            item = f"p{index}_"  # the file is named after the item: keep pass names out of paths
            writer.file_output_items.new(_FILE_ITEM_TYPES.get(socket.type, "RGBA"), item)
            tree.links.new(socket, writer.inputs[item])
            stems[name] = f"pass_{item}"
        scene.compositing_node_group = tree
        scene.render.use_compositing = True
        scene.render.compositor_device = "CPU"  # copying passes: no GPU shaders to compile for it
        bpy.ops.render.render(write_still=False, scene=scene.name)
    finally:
        scene.compositing_node_group = kept_group
        scene.render.use_compositing = kept_compositing
        scene.render.compositor_device = kept_device
        bpy.data.node_groups.remove(tree)
    return stems
