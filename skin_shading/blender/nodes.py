"""Build the node groups of ``node_groups/`` in Blender, and read them back.

A built tree carries the recorded graph's stamp (version and content digest)
in the custom property ``skin_shading_stamp``.  ``ensure_group`` returns an
up-to-date tree: it reuses a current one, rebuilds a stale one in place (so
every material that uses it follows), and never makes a duplicate.
"""

from __future__ import annotations

import runpy
from pathlib import Path

import bpy

from ..core.nodegraph import GROUP_INPUT, GROUP_OUTPUT, Graph
from ..errors import SkinShadingError

STAMP_KEY = "skin_shading_stamp"

#: Definition files, by model.
DEFINITIONS = {
    "WRAP": "skin_wrap_lighting.py",
    "PRE_INTEGRATED": "skin_pre_integrated.py",
    "LIGHT": "skin_light.py",
    "LIGHT_MIX": "skin_light_mix.py",
}


def definitions_dir() -> Path:
    """``node_groups/``: inside the installed package, or beside it in a source checkout."""
    package = Path(__file__).resolve().parents[1]
    for candidate in (package / "node_groups", package.parent / "node_groups"):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"node_groups/ not found next to {package}")


def record(model: str, params: dict) -> Graph:
    """Run the definition of ``model`` and return the recorded graph (no bpy needed)."""
    if model not in DEFINITIONS:
        raise ValueError(f"unknown model {model!r}; expected one of {sorted(DEFINITIONS)}")
    module = runpy.run_path(str(definitions_dir() / DEFINITIONS[model]))
    name = module["group_name"](params) if "group_name" in module else module["NAME"]
    graph = Graph(name, module["VERSION"], module.get("DESCRIPTION", ""))
    module["build"](graph, params)
    return graph


def socket(sockets, identifier):
    """The socket with ``identifier`` (names repeat on Math, Vector Math and Mix nodes)."""
    for item in sockets:
        if item.identifier == identifier:
            return item
    raise KeyError(f"no socket with identifier {identifier!r} (have {[s.identifier for s in sockets]})")


def _interface_sockets(tree, in_out):
    return {item.name: item for item in tree.interface.items_tree if item.item_type == "SOCKET" and item.in_out == in_out}


def _build_interface(tree, graph: Graph) -> None:
    for item in graph.interface:
        item_socket = tree.interface.new_socket(item["name"], in_out=item["in_out"], socket_type=item["socket_type"])
        item_socket.description = item["description"]
        if item["in_out"] == "INPUT":
            default = item["default"]
            if item["socket_type"] == "NodeSocketColor" and len(default) == 3:
                default = [*default, 1.0]
            item_socket.default_value = default
            item_socket.hide_value = item["hide_value"]
            if "min" in item:
                item_socket.min_value = item["min"]
            if "max" in item:
                item_socket.max_value = item["max"]


def _fill(tree, graph: Graph, images: dict) -> None:
    where = graph.layout()
    group_in = tree.nodes.new("NodeGroupInput")
    group_in.name = GROUP_INPUT
    group_out = tree.nodes.new("NodeGroupOutput")
    group_out.name = GROUP_OUTPUT
    for node in (group_in, group_out):
        node.location = where[node.name]
    for name, spec in graph.nodes.items():
        node = tree.nodes.new(spec["type"])
        node.name = name
        node.label = spec["label"] or ""
        node.location = where[name]
        for prop, value in spec["props"].items():
            if isinstance(value, str) and value.startswith("@"):
                key = value[1:]
                if key not in images:
                    raise KeyError(f"node {name!r} needs the image {key!r}")
                value = images[key]
            setattr(node, prop, value)
        for identifier, value in spec["inputs"].items():
            socket(node.inputs, identifier).default_value = value
    inputs = _interface_sockets(tree, "INPUT")
    outputs = _interface_sockets(tree, "OUTPUT")
    for src, src_socket, dst, dst_socket in graph.links:
        from_node, to_node = tree.nodes[src], tree.nodes[dst]
        from_id = inputs[src_socket].identifier if src == GROUP_INPUT else src_socket
        to_id = outputs[dst_socket].identifier if dst == GROUP_OUTPUT else dst_socket
        tree.links.new(socket(from_node.outputs, from_id), socket(to_node.inputs, to_id))


def _stamp(graph: Graph, images: dict) -> str:
    bound = ",".join(f"{key}={image.name}" for key, image in sorted(images.items()))
    return f"{graph.stamp()}|{bound}"


def ensure_group(graph: Graph, images: dict | None = None) -> bpy.types.ShaderNodeTree:
    """Return the tree named ``graph.name``, built or rebuilt from ``graph`` when its stamp differs."""
    images = images or {}
    stamp = _stamp(graph, images)
    tree = bpy.data.node_groups.get(graph.name)
    if tree is not None and (tree.bl_idname != "ShaderNodeTree" or STAMP_KEY not in tree):
        # Never rebuild a group the user made: only ours carry a stamp.
        raise SkinShadingError(
            f"a node group named '{graph.name}' exists and was not made by Skin Shading: rename it and apply again")
    if tree is not None and tree.get(STAMP_KEY) == stamp:
        return tree
    if tree is None:
        tree = bpy.data.node_groups.new(graph.name, "ShaderNodeTree")
    else:
        tree.nodes.clear()
        tree.interface.clear()
    tree.description = graph.description
    _build_interface(tree, graph)
    _fill(tree, graph, images)
    tree[STAMP_KEY] = stamp
    return tree


def _plain(value):
    if isinstance(value, (int, float, bool, str)):
        return value
    if isinstance(value, bpy.types.ID):
        return value
    try:
        return [float(x) for x in value]
    except TypeError:
        return value


def dump(tree, graph: Graph, images: dict | None = None) -> dict:
    """Read a built tree back into ``Graph.to_data()`` form, for the properties the graph sets."""
    images = images or {}
    by_image = {image.name: key for key, image in images.items()}
    inputs = {item.identifier: item for item in _interface_sockets(tree, "INPUT").values()}
    outputs = {item.identifier: item for item in _interface_sockets(tree, "OUTPUT").values()}
    interface = []
    for item in tree.interface.items_tree:
        if item.item_type != "SOCKET":
            continue
        entry = {"in_out": item.in_out, "name": item.name, "socket_type": item.socket_type, "description": item.description}
        if item.in_out == "INPUT":
            entry["default"] = _plain(item.default_value)
            entry["hide_value"] = bool(item.hide_value)
            recorded = next(r for r in graph.interface if r["name"] == item.name and r["in_out"] == "INPUT")
            for key, prop in (("min", "min_value"), ("max", "max_value")):
                if key in recorded:
                    entry[key] = float(getattr(item, prop))
            if item.socket_type == "NodeSocketColor" and len(recorded["default"]) == 3:
                entry["default"] = entry["default"][:3]
        interface.append(entry)
    nodes = {}
    for node in tree.nodes:
        if node.name in (GROUP_INPUT, GROUP_OUTPUT):
            continue
        recorded = graph.nodes.get(node.name, {"props": {}, "inputs": {}})
        props = {}
        for prop in recorded["props"]:
            value = getattr(node, prop)
            if isinstance(value, bpy.types.Image):
                value = f"@{by_image.get(value.name, value.name)}"
            props[prop] = _plain(value)
        constants = {ident: _plain(socket(node.inputs, ident).default_value) for ident in recorded["inputs"]}
        nodes[node.name] = {"type": node.bl_idname, "label": node.label, "props": props, "inputs": constants}
    links = []
    for link in tree.links:
        src, dst = link.from_node.name, link.to_node.name
        src_socket = inputs[link.from_socket.identifier].name if src == GROUP_INPUT else link.from_socket.identifier
        dst_socket = outputs[link.to_socket.identifier].name if dst == GROUP_OUTPUT else link.to_socket.identifier
        links.append([src, src_socket, dst, dst_socket])
    return {
        "name": tree.name,
        "version": graph.version if tree.get(STAMP_KEY, "").startswith(f"{graph.version}:") else None,
        "description": tree.description,
        "interface": [i for i in interface if i["in_out"] == "INPUT"] + [i for i in interface if i["in_out"] == "OUTPUT"],
        "nodes": {name: nodes[name] for name in sorted(nodes)},
        "links": sorted(links),
    }
