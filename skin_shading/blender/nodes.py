"""Build the node groups of ``node_groups/`` in Blender, and read them back.

A built tree carries the recorded graph's stamp (version and content digest)
in the custom property ``skin_shading_stamp``.  ``ensure_group`` returns an
up-to-date tree: it reuses a current one, rebuilds a stale one in place (so
every material that uses it follows), and never makes a duplicate.
"""

from __future__ import annotations

import re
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
    "TRANSMISSION": "skin_transmission.py",
    "MATERIAL": "skin_material.py",
}
#: Separates a per-material group's name from its material's ("Skin LUT · Head Skin").
OWNER_SEPARATOR = " · "
#: Longest data-block name every supported Blender keeps whole (4.2 cuts at 63 bytes; 5.0 at 255).
MAX_NAME_BYTES = 63


def owned_name(base: str, owner: str) -> str:
    """``base · owner``, shortened to fit ``MAX_NAME_BYTES`` with a digest of the whole owner's name (so
    that two long material names never share a data-block, and the same one always finds its own)."""
    import hashlib

    name = f"{base}{OWNER_SEPARATOR}{owner}"
    if len(name.encode()) <= MAX_NAME_BYTES:
        return name
    tag = "~" + hashlib.sha1(owner.encode()).hexdigest()[:6]
    room = MAX_NAME_BYTES - len(f"{base}{OWNER_SEPARATOR}".encode()) - len(tag)
    short = owner
    while short and len(short.encode()) > room:
        short = short[:-1]
    return f"{base}{OWNER_SEPARATOR}{short}{tag}"


def definitions_dir() -> Path:
    """``node_groups/``: inside the installed package, or beside it in a source checkout."""
    package = Path(__file__).resolve().parents[1]
    for candidate in (package / "node_groups", package.parent / "node_groups"):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"node_groups/ not found next to {package}")


_MODULES: dict = {}


def definition(model: str) -> dict:
    """The namespace of a definition file, run once per process."""
    if model not in DEFINITIONS:
        raise ValueError(f"unknown model {model!r}; expected one of {sorted(DEFINITIONS)}")
    path = definitions_dir() / DEFINITIONS[model]
    key = (model, path.stat().st_mtime_ns)
    if key not in _MODULES:
        _MODULES[key] = runpy.run_path(str(path))
    return _MODULES[key]


def record(model: str, params: dict, builder: str = "build") -> Graph:
    """Run the definition of ``model`` (its function ``builder``) and return the recorded graph (no bpy
    needed).  ``params["owner"]``, when set, names the material a per-material group belongs to."""
    module = definition(model)
    name = module["group_name"](params) if "group_name" in module else module["NAME"]
    if builder != "build":
        name = module[f"{builder}_name"](params)
    if params.get("owner"):
        name = owned_name(name, params["owner"])
    graph = Graph(name, module["VERSION"], module.get("DESCRIPTION", ""))
    module[builder](graph, params)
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


def _bound(bound: dict, value, where: str):
    """The data-block a recorded ``"@key"`` stands for."""
    key = value[1:]
    if key not in bound:
        raise KeyError(f"{where} needs the data-block {key!r}")
    return bound[key]


def set_props(node, spec: dict, bound: dict) -> None:
    """Set a recorded node's properties (``"@key"`` values bound to data-blocks)."""
    for prop, value in spec["props"].items():
        if isinstance(value, str) and value.startswith("@"):
            value = _bound(bound, value, f"node {node.name!r}")
        if getattr(node, prop) != value:
            setattr(node, prop, value)


def new_node(tree, name: str, spec: dict, bound: dict, location):
    """A node built from its recorded ``spec``: name, label, properties and constant inputs."""
    node = tree.nodes.new(spec["type"])
    node.name = name
    node.label = spec["label"] or ""
    node.location = location
    set_props(node, spec, bound)  # a group node's sockets exist only once its tree is set
    set_constants(node, spec)
    return node


def set_constants(node, spec: dict) -> None:
    for key, value in spec["inputs"].items():
        _assign(input_socket(node, spec, key), value)
    for key, value in spec.get("output_values", {}).items():
        _assign(output_socket(node, spec, key), value)


def _assign(target, value) -> None:
    """Set a socket's value; an RGB constant on an RGBA socket gets alpha 1."""
    if isinstance(value, list) and len(value) == 3 and len(target.default_value) == 4:
        value = [*value, 1.0]
    target.default_value = value


def input_socket(node, spec: dict, key: str):
    """A recorded node's input ``key``: its name on a group node, else its identifier."""
    return node.inputs[key] if spec.get("by_name") else socket(node.inputs, key)


def output_socket(node, spec: dict, key: str):
    return node.outputs[key] if spec.get("by_name") else socket(node.outputs, key)


def link_sockets(tree, graph: Graph, link):
    """(from socket, to socket) of a recorded link in ``tree``."""
    src, src_socket, dst, dst_socket = link
    from_node, to_node = tree.nodes[src], tree.nodes[dst]
    if src == GROUP_INPUT:
        from_sock = socket(from_node.outputs, _interface_sockets(tree, "INPUT")[src_socket].identifier)
    else:
        from_sock = output_socket(from_node, graph.nodes[src], src_socket)
    if dst == GROUP_OUTPUT:
        to_sock = socket(to_node.inputs, _interface_sockets(tree, "OUTPUT")[dst_socket].identifier)
    else:
        to_sock = input_socket(to_node, graph.nodes[dst], dst_socket)
    return from_sock, to_sock


def add_driver(tree, node, spec: dict, driver_spec: dict, bound: dict):
    """Add a recorded driver to ``node``'s input (AVERAGE or a simple expression: no Python needed)."""
    target = input_socket(node, spec, driver_spec["input"])
    index = driver_spec["index"]
    if index is None:
        driver = target.driver_add("default_value").driver
    else:
        driver = target.driver_add("default_value", index).driver
    if driver_spec["expression"] is None:
        driver.type = "AVERAGE"
    else:
        driver.type = "SCRIPTED"
        driver.expression = driver_spec["expression"]
    for var_name, id_type, key, path in driver_spec["variables"]:
        var = driver.variables.new()
        var.name = var_name
        var.type = "SINGLE_PROP"
        var.targets[0].id_type = id_type
        var.targets[0].id = _bound(bound, key, f"the driver of {node.name!r}")
        var.targets[0].data_path = path
    return driver


def remove_drivers(tree, node_names=None) -> None:
    """Remove the drivers of ``tree`` (only those on the nodes ``node_names``, when given)."""
    anim = tree.animation_data
    if anim is None:
        return
    for fcurve in list(anim.drivers):
        if node_names is None or _driven_node(fcurve.data_path) in node_names:
            anim.drivers.remove(fcurve)


_DRIVER_PATH = re.compile(r'^nodes\["((?:[^"\\]|\\.)*)"\]\.inputs\[(\d+)\]\.default_value$')


def _driven_node(data_path: str):
    match = _DRIVER_PATH.match(data_path)
    return match.group(1).replace('\\"', '"') if match else None


def _fill(tree, graph: Graph, bound: dict) -> None:
    where = graph.layout()
    group_in = tree.nodes.new("NodeGroupInput")
    group_in.name = GROUP_INPUT
    group_out = tree.nodes.new("NodeGroupOutput")
    group_out.name = GROUP_OUTPUT
    for node in (group_in, group_out):
        node.location = where[node.name]
    for name, spec in graph.nodes.items():
        new_node(tree, name, spec, bound, where[name])
    for link in graph.links:
        tree.links.new(*link_sockets(tree, graph, link))
    for driver_spec in graph.drivers:
        add_driver(tree, tree.nodes[driver_spec["node"]], graph.nodes[driver_spec["node"]], driver_spec, bound)


def _stamp(graph: Graph, bound: dict) -> str:
    ids = ",".join(f"{key}={datablock.name}" for key, datablock in sorted(bound.items()))
    return f"{graph.stamp()}|{ids}"


def _same_interface(tree, graph: Graph) -> bool:
    """Whether ``tree`` has the graph's sockets, in order (then the group nodes' sockets can stay)."""
    def signature(items):
        items = list(items)
        return [(i[0], i[1], i[2]) for i in items if i[0] == "INPUT"] + [(i[0], i[1], i[2]) for i in items if i[0] == "OUTPUT"]

    have = signature((i.in_out, i.name, i.socket_type) for i in tree.interface.items_tree if i.item_type == "SOCKET")
    want = signature((i["in_out"], i["name"], i["socket_type"]) for i in graph.interface)
    return have == want


def ensure_group(graph: Graph, images: dict | None = None, tree=None) -> bpy.types.ShaderNodeTree:
    """Return the tree named ``graph.name`` (or ``tree``, a group of ours), built or rebuilt in place
    from ``graph`` when its stamp differs.  ``images`` binds the graph's ``"@key"`` data-blocks.

    A rebuild that keeps the interface keeps every group node's input values and links: only the
    nodes inside are replaced (what a light change does to a material's group)."""
    bound = images or {}
    stamp = _stamp(graph, bound)
    if tree is None:
        tree = bpy.data.node_groups.get(graph.name)
    if tree is not None and (tree.bl_idname != "ShaderNodeTree" or STAMP_KEY not in tree):
        # Never rebuild a group the user made: only ours carry a stamp.
        raise SkinShadingError(
            f"a node group named '{graph.name}' exists and was not made by Skin Shading: rename it and apply again")
    if tree is not None and tree.get(STAMP_KEY) == stamp:
        return tree
    kept = None
    if tree is None:
        tree = bpy.data.node_groups.new(graph.name, "ShaderNodeTree")
    else:
        if tree.name != graph.name and bpy.data.node_groups.get(graph.name) is None:
            tree.name = graph.name
        remove_drivers(tree)
        tree.nodes.clear()
        if not _same_interface(tree, graph):
            kept = _keep_instances(tree)
            tree.interface.clear()
    tree.description = graph.description
    if len(tree.interface.items_tree) == 0:
        _build_interface(tree, graph)
    else:
        _update_interface(tree, graph)
    _fill(tree, graph, bound)
    if kept is not None:
        _restore_instances(kept, graph)
    tree[STAMP_KEY] = stamp
    return tree


def _group_instances(tree):
    """(node tree, group node) for every group node that instances ``tree``."""
    owners = [m.node_tree for m in bpy.data.materials if m.node_tree is not None] + list(bpy.data.node_groups)
    return [(owner, node) for owner in owners for node in owner.nodes
            if node.type == "GROUP" and node.node_tree == tree]


def _keep_instances(tree) -> list:
    """What the group nodes of ``tree`` hold before its interface is rebuilt: per socket (by name, and by
    position for a socket renamed by an older version) the value and the links."""
    kept = []
    for owner, node in _group_instances(tree):
        # Values copied out: an RNA array still points into the socket, which the rebuild frees.
        inputs = [(i, s.name, _copy(getattr(s, "default_value", None)) if not s.is_linked else None,
                   [link.from_socket for link in s.links]) for i, s in enumerate(node.inputs)]
        outputs = [(i, s.name, None, [link.to_socket for link in s.links]) for i, s in enumerate(node.outputs)]
        kept.append((owner, node.name, inputs, outputs))
    return kept


def _copy(value):
    if value is None or isinstance(value, (int, float, bool, str)):
        return value
    try:
        return tuple(value)
    except TypeError:
        return None


def _restore_instances(kept, graph: Graph) -> None:
    want_in = [i["name"] for i in graph.interface if i["in_out"] == "INPUT"]
    want_out = [i["name"] for i in graph.interface if i["in_out"] == "OUTPUT"]
    for owner, name, inputs, outputs in kept:
        node = owner.nodes.get(name)
        if node is None:
            continue
        for sockets, wanted, records, is_input in ((node.inputs, want_in, inputs, True),
                                                   (node.outputs, want_out, outputs, False)):
            for index, socket_name, value, others in records:
                target_name = socket_name if socket_name in wanted else (
                    wanted[index] if index < len(wanted) and wanted[index] not in (r[1] for r in records) else None)
                if target_name is None or target_name not in sockets:
                    continue
                target = sockets[target_name]
                if value is not None and hasattr(target, "default_value"):
                    try:
                        target.default_value = value
                    except (TypeError, ValueError):
                        pass
                for other in others:
                    owner.links.new(other, target) if is_input else owner.links.new(target, other)


def _update_interface(tree, graph: Graph) -> None:
    """Descriptions, limits and defaults of a kept interface (its sockets, and so the values set on
    every group node, stay)."""
    sockets = {(i.in_out, i.name): i for i in tree.interface.items_tree if i.item_type == "SOCKET"}
    for item in graph.interface:
        target = sockets[(item["in_out"], item["name"])]
        target.description = item["description"]
        if item["in_out"] != "INPUT":
            continue
        default = item["default"]
        if item["socket_type"] == "NodeSocketColor" and len(default) == 3:
            default = [*default, 1.0]
        target.default_value = default
        target.hide_value = item["hide_value"]
        if "min" in item:
            target.min_value = item["min"]
        if "max" in item:
            target.max_value = item["max"]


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
    by_pointer = {datablock.as_pointer(): key for key, datablock in images.items()}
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
    driven = {(d["node"], d["input"]) for d in graph.drivers}
    for node in tree.nodes:
        if node.name in (GROUP_INPUT, GROUP_OUTPUT):
            continue
        recorded = graph.nodes.get(node.name, {"props": {}, "inputs": {}})
        props = {}
        for prop in recorded["props"]:
            value = getattr(node, prop)
            if isinstance(value, bpy.types.ID):
                value = f"@{by_pointer.get(value.as_pointer(), by_image.get(value.name, value.name))}"
            props[prop] = _plain(value)
        constants = {key: _plain(input_socket(node, recorded, key).default_value) for key in recorded["inputs"]}
        for key, value in recorded["inputs"].items():  # an RGB constant on an RGBA socket (see _assign)
            if isinstance(value, list) and isinstance(constants[key], list) and len(constants[key]) > len(value):
                constants[key] = constants[key][:len(value)]
            if (node.name, key) in driven:  # its value is the driver's (compared under "drivers")
                constants[key] = value
        nodes[node.name] = {"type": node.bl_idname, "label": node.label, "props": props, "inputs": constants}
        nodes[node.name].update({key: recorded[key] for key in recorded if key not in nodes[node.name]})
    links = []
    by_name = {name for name, spec in graph.nodes.items() if spec.get("by_name")}
    for link in tree.links:
        src, dst = link.from_node.name, link.to_node.name
        if src == GROUP_INPUT:
            src_socket = inputs[link.from_socket.identifier].name
        else:
            src_socket = link.from_socket.name if src in by_name else link.from_socket.identifier
        if dst == GROUP_OUTPUT:
            dst_socket = outputs[link.to_socket.identifier].name
        else:
            dst_socket = link.to_socket.name if dst in by_name else link.to_socket.identifier
        links.append([src, src_socket, dst, dst_socket])
    drivers = []
    anim = tree.animation_data
    for fcurve in (anim.drivers if anim is not None else []):
        node_name = _driven_node(fcurve.data_path)
        node = tree.nodes.get(node_name) if node_name else None
        if node is None:
            drivers.append({"node": node_name, "input": fcurve.data_path, "index": None, "expression": None,
                            "variables": []})
            continue
        index = int(_DRIVER_PATH.match(fcurve.data_path).group(2))
        target = node.inputs[index]
        spec = graph.nodes.get(node_name, {})
        array_index = fcurve.array_index if hasattr(target.default_value, "__len__") else None
        driver = fcurve.driver
        drivers.append({
            "node": node_name, "input": target.name if spec.get("by_name") else target.identifier, "index": array_index,
            "expression": None if driver.type == "AVERAGE" else driver.expression,
            "variables": [[v.name, v.targets[0].id_type,
                           f"@{by_pointer.get(v.targets[0].id.as_pointer(), '?') if v.targets[0].id else '?'}",
                           v.targets[0].data_path] for v in driver.variables]})
    from ..core.nodegraph import _driver_key

    extra = {"drivers": sorted(drivers, key=_driver_key)} if drivers else {}
    return extra | {
        "name": tree.name,
        "version": graph.version if tree.get(STAMP_KEY, "").startswith(f"{graph.version}:") else None,
        "description": tree.description,
        "interface": [i for i in interface if i["in_out"] == "INPUT"] + [i for i in interface if i["in_out"] == "OUTPUT"],
        "nodes": {name: nodes[name] for name in sorted(nodes)},
        "links": sorted(links),
    }


# -- a material's tree: the add-on's nodes kept in step, the user's left alone ------------------------

#: Custom property on the material-tree nodes the add-on made: "managed" (kept in step with the
#: recorded graph on every build) or "seeded" (made once from the original material, then the user's).
ROLE_KEY = "skin_shading_role"


def reconcile(tree, graph: Graph, bound: dict, *, first: bool) -> None:
    """Bring a material's ``tree`` to ``graph`` and touch nothing of the user's.

    - nodes the graph marks ``seeded`` (the textures taken over from the original material) and their
      links are made only when ``first``; after that they are the user's;
    - every other node of the graph is the add-on's ("managed"): made when missing, its properties
      set, its constant inputs set unless the graph says ``keep_values`` (the group node, whose input
      values are the user's controls, and the Cycles BSDF), removed when the graph drops it;
    - a recorded link into a managed node's input is made unless the user linked something of their
      own there (then theirs stays); links the user made anywhere else stay;
    - a user's node with one of the add-on's names is renamed, never removed.
    """
    where = graph.layout()
    wanted = {name for name, spec in graph.nodes.items() if first or not spec.get("seeded")}
    stale = [node for node in tree.nodes if node.get(ROLE_KEY) == "managed" and node.name not in graph.nodes]
    remove_drivers(tree, {node.name for node in stale} | {d["node"] for d in graph.drivers})
    for node in stale:
        tree.nodes.remove(node)
    for name in sorted(wanted):
        spec = graph.nodes[name]
        node = tree.nodes.get(name)
        if node is not None and (node.get(ROLE_KEY) != "managed" or node.bl_idname != spec["type"]) and (
                first or not spec.get("seeded")):
            if node.get(ROLE_KEY) == "managed":
                tree.nodes.remove(node)
            else:
                node.name = f"{name} (yours)"  # a node of the user's with our name steps aside
            node = None
        if node is None:
            node = new_node(tree, name, spec, bound, where[name])
            node[ROLE_KEY] = "seeded" if spec.get("seeded") else "managed"
            group_values = spec.get("values") or {}
            for key, value in group_values.items():
                _assign(node.inputs[key], value)
            continue
        set_props(node, spec, bound)
        if not spec.get("keep_values"):
            set_constants(node, spec)
    for link in graph.links:
        src, _, dst, _ = link
        if dst not in wanted or src not in tree.nodes or tree.nodes[src].get(ROLE_KEY) is None:
            continue  # a seeded node the user removed (or a later build): their choice
        from_sock, to_sock = link_sockets(tree, graph, link)
        if to_sock.is_linked:
            current = to_sock.links[0]
            if current.from_socket == from_sock:
                continue
            if current.from_node.get(ROLE_KEY) != "managed" or not first and graph.nodes[src].get("seeded"):
                continue  # the user's own link stays
            tree.links.remove(current)
        elif graph.nodes[src].get("seeded") and not first:
            continue  # unlinked by the user
        tree.links.new(from_sock, to_sock)
    recorded = {(src, dst) for src, _, dst, _ in graph.links}
    for link in list(tree.links):
        a, b = link.from_node, link.to_node
        if a.get(ROLE_KEY) == "managed" and b.get(ROLE_KEY) == "managed" and (a.name, b.name) not in recorded:
            tree.links.remove(link)
    for name in wanted:
        _mirror(tree, tree.nodes[name], graph.nodes[name])
    for driver_spec in graph.drivers:
        add_driver(tree, tree.nodes[driver_spec["node"]], graph.nodes[driver_spec["node"]], driver_spec, bound)


def _mirror(tree, node, spec: dict) -> None:
    """Inputs of ``node`` fed like inputs of another node (the Cycles BSDF reads the textures that
    feed the skin group), as the graph's ``mirror`` {input: (node, input)} says."""
    for target_name, (source_node, source_name) in spec.get("mirror", {}).items():
        source = tree.nodes[source_node].inputs[source_name]
        target = node.inputs[target_name]
        want = source.links[0].from_socket if source.is_linked else None
        if target.is_linked:
            if want is not None and target.links[0].from_socket == want:
                continue
            tree.links.remove(target.links[0])
        if want is not None:
            tree.links.new(want, target)
        elif hasattr(source, "default_value") and target.type == source.type:
            target.default_value = source.default_value


def node_count(material_or_tree) -> int:
    """The material's nodes after inlining: every node of its tree and, for each group node, the nodes of
    its group (nested groups too, once per instance), without the group nodes themselves, group inputs
    and outputs, frames and reroutes.  Roughly what EEVEE turns into shader code."""
    tree = getattr(material_or_tree, "node_tree", material_or_tree)
    if tree is None:
        return 0
    count = 0
    for node in tree.nodes:
        if node.type == "GROUP":
            count += node_count(node.node_tree) if node.node_tree is not None else 0
        elif node.type not in ("GROUP_INPUT", "GROUP_OUTPUT", "FRAME", "REROUTE"):
            count += 1
    return count
