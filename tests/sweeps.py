"""Sweep scenes: an orthographic camera sees a plane whose pixels feed a node group known inputs.

The plane spans x, y in [-1, 1] (object space = world space); the camera looks down -Z and a
W x H render puts pixel (i, j)'s centre at x = (i + 0.5) / W * 2 - 1, y = (j + 0.5) / H * 2 - 1.
Each sweep material computes the group's inputs from (x, y) with Math nodes, in the same way
as the numpy functions ``inputs_at`` below, and emits the group's output.
"""

from __future__ import annotations

import math

import numpy as np


def pixel_centres(width, height):
    """(x, y) of every pixel centre, arrays (H, W), row 0 at the bottom."""
    x = (np.arange(width) + 0.5) / width * 2 - 1
    y = (np.arange(height) + 0.5) / height * 2 - 1
    return np.meshgrid(x, y)


def make_sweep_scene(bpy, size):
    """An empty scene with the plane and the camera; returns (scene, plane)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_plane_add(size=2.0, location=(0, 0, 0))
    plane = bpy.context.active_object
    bpy.ops.object.camera_add(location=(0, 0, 5), rotation=(0, 0, 0))
    camera = bpy.context.active_object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 2.0
    scene.camera = camera
    from skin_shading.blender.render import configure_eevee

    configure_eevee(scene, size, size, samples=1)
    # No lights here, the groups' outputs are emitted: EEVEE's shadow pass would only cost time (on llvmpipe
    # about 1.5 s a sample, lights or none).
    scene.eevee.use_shadows = False
    from skin_shading.blender.render import plain_world

    plain_world(scene, (0.0, 0.0, 0.0))
    return scene, plane


class _Builder:
    def __init__(self, tree):
        self.tree = tree

    def math(self, op, a, b=None):
        node = self.tree.nodes.new("ShaderNodeMath")
        node.operation = op
        for socket, value in zip(node.inputs, (a, b)):
            if value is None:
                continue
            if isinstance(value, (int, float)):
                socket.default_value = value
            else:
                self.tree.links.new(value, socket)
        return node.outputs[0]

    def xyz(self, x, y, z):
        node = self.tree.nodes.new("ShaderNodeCombineXYZ")
        for socket, value in zip(node.inputs, (x, y, z)):
            if isinstance(value, (int, float)):
                socket.default_value = value
            else:
                self.tree.links.new(value, socket)
        return node.outputs[0]


def angle_normal(b, coord, scale):
    """(sin a, 0, cos a) with a = coord * scale, as nodes."""
    angle = b.math("MULTIPLY", coord, scale)
    return b.xyz(b.math("SINE", angle), 0.0, b.math("COSINE", angle))


def sweep_material(bpy, plane, group, constants, wiring):
    """Material on ``plane``: group node with ``constants`` and per-pixel ``wiring(builder, x, y) -> {input: socket}``."""
    material = bpy.data.materials.new("sweep")
    if bpy.app.version < (5, 0, 0):  # always on from 5.0, and deprecated there
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    coords = tree.nodes.new("ShaderNodeTexCoord")
    separate = tree.nodes.new("ShaderNodeSeparateXYZ")
    tree.links.new(coords.outputs["Object"], separate.inputs["Vector"])
    node = tree.nodes.new("ShaderNodeGroup")
    node.node_tree = group
    for name, value in constants.items():
        node.inputs[name].default_value = value
    b = _Builder(tree)
    for name, socket in wiring(b, separate.outputs["X"], separate.outputs["Y"]).items():
        tree.links.new(socket, node.inputs[name])
    emission = tree.nodes.new("ShaderNodeEmission")
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    plane.data.materials.clear()
    plane.data.materials.append(material)
    return material, node, emission


def emit(material, node, emission, output_name):
    tree = material.node_tree
    for link in list(emission.inputs["Color"].links):
        tree.links.remove(link)
    tree.links.new(node.outputs[output_name], emission.inputs["Color"])


# Angles used by the sweeps: x in [-1, 1] -> normal angle in [-pi, pi] (N.L covers [-1, 1]).
NORMAL_SCALE = math.pi
VIEW_SCALE = 0.5 * math.pi
