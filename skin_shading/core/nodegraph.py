"""A pure-Python description of a shader node group (no bpy).

The files in ``node_groups/`` describe each group by calling a ``build(g,
params)`` function on a :class:`Graph`.  Arithmetic on :class:`Socket` objects
records Math / Vector Math nodes, so a definition reads like the shader it
replaces (``wrapped = (n_dot_l + wrap) / (wrap + 1.0)``).  The recorded graph
is plain data (``Graph.to_data()``): the add-on instantiates it with bpy, a
test reads the built tree back and compares, and its digest is the version
stamp that tells a stale group in a user's file from a current one.

Sockets are addressed by identifier (``"Value_001"``), never by index; the sockets of a group
node, whose identifiers Blender makes up, by name.  Besides math the recorder knows group nodes
(``group``), any other node with its output sockets (``node`` + ``socket``), and drivers
(``driver``): everything a whole material needs, so that a material, like a group, is one recorded
graph that the add-on builds and a test reads back.  Data-blocks (images, sub-groups, lights) are
named by keys (``"@lut"``) and bound when the graph is built.
"""

from __future__ import annotations

import hashlib
import json
import numbers
from dataclasses import dataclass

__all__ = ["GROUP_INPUT", "GROUP_OUTPUT", "Graph", "Socket"]

GROUP_INPUT = "Group Input"
GROUP_OUTPUT = "Group Output"

#: Interface socket kinds and their Blender socket types.
SOCKET_TYPES = {"FLOAT": "NodeSocketFloat", "VECTOR": "NodeSocketVector", "COLOR": "NodeSocketColor",
                "SHADER": "NodeSocketShader"}
#: Socket kinds by Blender socket type (for a sub-group's outputs).
SOCKET_KINDS = {value: key for key, value in SOCKET_TYPES.items()}
#: Input socket identifiers of the Math and Vector Math nodes.
_MATH_INPUTS = ("Value", "Value_001", "Value_002")
_VECTOR_INPUTS = ("Vector", "Vector_001", "Vector_002")
#: Vector Math operations whose result is the float output "Value".
_VECTOR_TO_FLOAT = {"DOT_PRODUCT", "LENGTH", "DISTANCE"}


@dataclass(frozen=True)
class Socket:
    """An output socket of a recorded node: ``node`` name, socket ``name`` (identifier), ``kind``."""

    graph: Graph
    node: str
    name: str
    kind: str  # "FLOAT", "VECTOR", "COLOR" or "SHADER"

    def _binary(self, other, op, reverse=False):
        a, b = (other, self) if reverse else (self, other)
        if _kind(a) == "FLOAT" and _kind(b) == "FLOAT":
            return self.graph.math(op, a, b)
        if op == "MULTIPLY" and "FLOAT" in (_kind(a), _kind(b)):
            vector, scale = (a, b) if _kind(b) == "FLOAT" else (b, a)
            return self.graph.vmath("SCALE", vector, scale=scale)
        return self.graph.vmath(op, a, b)

    def __add__(self, other):
        return self._binary(other, "ADD")

    def __radd__(self, other):
        return self._binary(other, "ADD", reverse=True)

    def __sub__(self, other):
        return self._binary(other, "SUBTRACT")

    def __rsub__(self, other):
        return self._binary(other, "SUBTRACT", reverse=True)

    def __mul__(self, other):
        return self._binary(other, "MULTIPLY")

    def __rmul__(self, other):
        return self._binary(other, "MULTIPLY", reverse=True)

    def __truediv__(self, other):
        return self._binary(other, "DIVIDE")

    def __rtruediv__(self, other):
        return self._binary(other, "DIVIDE", reverse=True)

    def __neg__(self):
        return self * -1.0

    def __hash__(self):
        return hash((self.node, self.name))


def _kind(value) -> str:
    if isinstance(value, Socket):
        if value.kind == "SHADER":
            raise TypeError(f"no arithmetic on the shader socket {value.node}.{value.name}")
        return value.kind
    if isinstance(value, numbers.Real):
        return "FLOAT"
    if isinstance(value, (tuple, list)) and len(value) in (3, 4):
        return "VECTOR"
    raise TypeError(f"cannot use {value!r} in a node graph")


def _driver_key(driver: dict):
    return (driver["node"], driver["input"], -1 if driver["index"] is None else driver["index"])


def _constant(value):
    if isinstance(value, numbers.Real):
        return float(value)
    return [float(x) for x in value]


class Graph:
    """Records the nodes, links and interface of one node group."""

    def __init__(self, name: str, version: int, description: str = ""):
        self.name = name
        self.version = int(version)
        self.description = description
        self.interface: list[dict] = []
        self.nodes: dict[str, dict] = {}
        self.links: list[tuple[str, str, str, str]] = []
        self.drivers: list[dict] = []
        self._outputs: dict[str, Socket] = {}

    # -- interface ---------------------------------------------------------
    def input(self, name, kind, default, *, description, min=None, max=None, hide_value=False) -> Socket:
        """Declare a group input; returns the Group Input socket to wire from."""
        if any(item["name"] == name and item["in_out"] == "INPUT" for item in self.interface):
            raise ValueError(f"duplicate input {name!r}")
        if kind not in SOCKET_TYPES:
            raise ValueError(f"unknown socket kind {kind!r}")
        item = {"in_out": "INPUT", "name": name, "socket_type": SOCKET_TYPES[kind], "default": _constant(default),
                "description": description, "hide_value": bool(hide_value)}
        if min is not None:
            item["min"] = float(min)
        if max is not None:
            item["max"] = float(max)
        self.interface.append(item)
        return Socket(self, GROUP_INPUT, name, kind)

    def output(self, name, kind, value: Socket, *, description) -> None:
        """Declare a group output fed by ``value``."""
        if kind not in SOCKET_TYPES:
            raise ValueError(f"unknown socket kind {kind!r}")
        if name in self._outputs:
            raise ValueError(f"duplicate output {name!r}")
        self.interface.append({"in_out": "OUTPUT", "name": name, "socket_type": SOCKET_TYPES[kind],
                               "description": description})
        self._outputs[name] = value
        self._link(value, GROUP_OUTPUT, name)

    # -- nodes ---------------------------------------------------------------
    def node(self, node_type: str, label: str, props: dict | None = None, inputs: dict | None = None, *,
             by_name: bool = False, extra: dict | None = None) -> str:
        """Add a node; ``inputs`` maps input identifiers (names when ``by_name``) to sockets or constants.
        ``extra`` holds builder hints that are part of the recorded data (e.g. ``{"keep_values": True}``).
        Returns its name."""
        base = label or node_type
        name, count = base, 1
        while name in self.nodes or name in (GROUP_INPUT, GROUP_OUTPUT):
            name = f"{base}.{count:03d}"
            count += 1
        self.nodes[name] = {"type": node_type, "label": label, "props": dict(props or {}), "inputs": {}}
        if by_name:
            self.nodes[name]["by_name"] = True
        if extra:
            self.nodes[name].update(extra)
        for identifier, value in (inputs or {}).items():
            if isinstance(value, Socket):
                self._link(value, name, identifier)
            else:
                self.nodes[name]["inputs"][identifier] = _constant(value)
        return name

    def _link(self, socket: Socket, to_node: str, to_socket: str) -> None:
        if socket.graph is not self:
            raise ValueError("socket belongs to another graph")
        self.links.append((socket.node, socket.name, to_node, to_socket))

    def link(self, socket: Socket, to_node: str, to_socket: str) -> None:
        """Link ``socket`` into an input of a recorded node (after the node was added)."""
        if to_node not in self.nodes:
            raise ValueError(f"no node {to_node!r}")
        self._link(socket, to_node, to_socket)

    def socket(self, node: str, name: str, kind: str) -> Socket:
        """The output ``name`` (identifier, or name on a group node) of a recorded node."""
        if node not in self.nodes and node != GROUP_INPUT:
            raise ValueError(f"no node {node!r}")
        if kind not in SOCKET_TYPES:
            raise ValueError(f"unknown socket kind {kind!r}")
        return Socket(self, node, name, kind)

    def group(self, label: str, tree_key: str, outputs, inputs: dict | None = None, *, extra=None) -> dict:
        """A group node whose tree is bound at build time by ``tree_key``; ``outputs`` lists the
        sub-group's (name, kind) outputs, or is its recorded ``Graph``.  Inputs and outputs by name.
        Returns {output name: Socket} (and the node's name under ``"_node"``)."""
        if isinstance(outputs, Graph):
            outputs = [(i["name"], SOCKET_KINDS[i["socket_type"]]) for i in outputs.interface if i["in_out"] == "OUTPUT"]
        name = self.node("ShaderNodeGroup", label, {"node_tree": f"@{tree_key}"}, inputs, by_name=True, extra=extra)
        found = {out: Socket(self, name, out, kind) for out, kind in outputs}
        found["_node"] = name
        return found

    def driver(self, node: str, input_name: str, index, expression, variables) -> None:
        """Drive ``node``'s input ``input_name`` (identifier, or name on a group node; component ``index``
        or None) by ``expression`` (None: the AVERAGE of the variables, which needs no Python) over
        ``variables``: (name, id type, "@key" of the bound data-block, RNA path) each."""
        if node not in self.nodes:
            raise ValueError(f"no node {node!r}")
        self.drivers.append({"node": node, "input": input_name, "index": index, "expression": expression,
                             "variables": [list(v) for v in variables]})

    def math(self, operation, a, b=None, c=None, *, clamp=False, label=None) -> Socket:
        values = [a, b, c]
        inputs = {ident: v for ident, v in zip(_MATH_INPUTS, values) if v is not None}
        name = self.node("ShaderNodeMath", label or operation.title().replace("_", " "),
                         {"operation": operation, "use_clamp": bool(clamp)}, inputs)
        return Socket(self, name, "Value", "FLOAT")

    def vmath(self, operation, a, b=None, *, scale=None, label=None) -> Socket:
        inputs = {ident: v for ident, v in zip(_VECTOR_INPUTS, [a, b]) if v is not None}
        if scale is not None:
            inputs["Scale"] = scale
        name = self.node("ShaderNodeVectorMath", label or operation.title().replace("_", " "),
                         {"operation": operation}, inputs)
        if operation in _VECTOR_TO_FLOAT:
            return Socket(self, name, "Value", "FLOAT")
        return Socket(self, name, "Vector", "VECTOR")

    # Readable helpers used by the definitions.
    def maximum(self, a, b, label=None):
        return self.math("MAXIMUM", a, b, label=label)

    def minimum(self, a, b, label=None):
        return self.math("MINIMUM", a, b, label=label)

    def power(self, base, exponent, label=None):
        return self.math("POWER", base, exponent, label=label)

    def saturate(self, value, label=None):
        return self.math("ADD", value, 0.0, clamp=True, label=label or "Saturate")

    def greater_than(self, value, threshold, label=None):
        return self.math("GREATER_THAN", value, threshold, label=label)

    def multiply_add(self, value, multiplier, addend, label=None):
        return self.math("MULTIPLY_ADD", value, multiplier, addend, label=label)

    def texel(self, coord, size: int, name: str):
        """(first texel index, blend weight) of an explicit bilinear lookup at grid coordinate ``coord``
        in [0, 1] over ``size`` texel centres (the last pair of texels serves coord = 1)."""
        position = coord * float(size - 1)
        first = self.math("FLOOR", self.minimum(position, float(size - 2), label=f"{name} Clamp"), label=f"{name} Index")
        return first, position - first

    def lut_rows(self, curvature, height: int, min_radius_mm: float):
        """The pre-integrated LUT's two rows and their blend weight at ``curvature`` (1/mm): (v0, v1, weight),
        texture coordinates of the rows' texel centres (``skin_shading.core.lut.LutAxes``: s = clamp(curvature x
        r_min, 0, 1) on H rows)."""
        return self.lut_rows_at(self.saturate(curvature * float(min_radius_mm), label="Curvature Axis"), height)

    def lut_rows_at(self, s, height: int):
        """``lut_rows`` at the LUT's row axis s in [0, 1] (the curvature axis, already computed)."""
        row0, weight = self.texel(s, height, "Row")
        v0 = self.multiply_add(row0, 1.0 / height, 0.5 / height, label="v0")
        v1 = self.multiply_add(row0, 1.0 / height, 1.5 / height, label="v1")
        return v0, v1, weight

    def dot(self, a, b, label=None):
        return self.vmath("DOT_PRODUCT", a, b, label=label or "Dot")

    def normalize(self, a, label=None):
        return self.vmath("NORMALIZE", a, label=label or "Normalize")

    def mix(self, factor, a, b, *, kind="VECTOR", label=None, clamp_factor=True) -> Socket:
        """lerp(a, b, factor) with the Mix node (``kind`` FLOAT, VECTOR or COLOR).  ``clamp_factor=False`` where
        the factor is in [0, 1] by construction (a texel's blend weight): the clamp is two more operations a
        pixel in EEVEE's shader."""
        suffix = {"FLOAT": "Float", "VECTOR": "Vector", "COLOR": "Color"}[kind]
        data_type = {"FLOAT": "FLOAT", "VECTOR": "VECTOR", "COLOR": "RGBA"}[kind]
        props = {"data_type": data_type}
        if not clamp_factor:
            props["clamp_factor"] = False
        if kind == "VECTOR":
            props["factor_mode"] = "UNIFORM"
        if kind == "COLOR":
            props["blend_type"] = "MIX"
        name = self.node("ShaderNodeMix", label or "Mix", props,
                         {"Factor_Float": factor, f"A_{suffix}": a, f"B_{suffix}": b})
        return Socket(self, name, f"Result_{suffix}", kind)

    def smoothstep(self, edge0, edge1, x, label=None) -> Socket:
        """Hermite smoothstep with the Map Range node; reversed edges mirror it, equal edges give 0."""
        name = self.node("ShaderNodeMapRange", label or "Smoothstep",
                         {"data_type": "FLOAT", "interpolation_type": "SMOOTHSTEP", "clamp": True},
                         {"Value": x, "From Min": edge0, "From Max": edge1, "To Min": 0.0, "To Max": 1.0})
        return Socket(self, name, "Result", "FLOAT")

    def separate_color(self, color, label=None):
        name = self.node("ShaderNodeSeparateColor", label or "Separate Color", {"mode": "RGB"}, {"Color": color})
        return tuple(Socket(self, name, channel, "FLOAT") for channel in ("Red", "Green", "Blue"))

    def combine_color(self, red, green, blue, label=None) -> Socket:
        name = self.node("ShaderNodeCombineColor", label or "Combine Color", {"mode": "RGB"},
                         {"Red": red, "Green": green, "Blue": blue})
        return Socket(self, name, "Color", "COLOR")

    def combine_xyz(self, x, y, z, label=None) -> Socket:
        name = self.node("ShaderNodeCombineXYZ", label or "Combine XYZ", {}, {"X": x, "Y": y, "Z": z})
        return Socket(self, name, "Vector", "VECTOR")

    def image(self, vector, image_key: str, *, interpolation="Linear", extension="EXTEND", label=None) -> Socket:
        """An Image Texture node; the image is bound at build time by ``image_key``."""
        name = self.node("ShaderNodeTexImage", label or "Image",
                         {"image": f"@{image_key}", "interpolation": interpolation, "extension": extension},
                         {"Vector": vector})
        return Socket(self, name, "Color", "COLOR")

    # -- data ----------------------------------------------------------------
    def to_data(self) -> dict:
        """The graph as plain, JSON-serialisable data (stable order)."""
        return {
            "name": self.name,
            "version": self.version,
            "description": self.description,
            # Inputs then outputs, each in declaration order (Blender lists outputs first).
            "interface": [i for i in self.interface if i["in_out"] == "INPUT"]
            + [i for i in self.interface if i["in_out"] == "OUTPUT"],
            "nodes": {name: self.nodes[name] for name in sorted(self.nodes)},
            "links": sorted(list(link) for link in self.links),
        } | ({"drivers": sorted(self.drivers, key=_driver_key)} if self.drivers else {})

    @staticmethod
    def rounded(data, digits: int = 6):
        """``data`` with every float rounded, to compare a built tree (float32) with its source."""
        if isinstance(data, float):
            return round(data, digits)
        if isinstance(data, dict):
            return {k: Graph.rounded(v, digits) for k, v in data.items()}
        if isinstance(data, (list, tuple)):
            return [Graph.rounded(v, digits) for v in data]
        return data

    def digest(self) -> str:
        text = json.dumps(self.to_data(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def stamp(self) -> str:
        """Version stamp stored on the built tree: version and content digest."""
        return f"{self.version}:{self.digest()}"

    def layout(self) -> dict[str, tuple[float, float]]:
        """Node locations: columns by longest path from the group input."""
        depth = {GROUP_INPUT: 0}
        incoming: dict[str, list[str]] = {}
        for src, _, dst, _ in self.links:
            incoming.setdefault(dst, []).append(src)

        def column(name, seen=()):
            if name in depth:
                return depth[name]
            if name in seen:
                raise ValueError(f"cycle in node graph at {name!r}")
            depth[name] = 1 + max((column(src, seen + (name,)) for src in incoming.get(name, [])), default=0)
            return depth[name]

        for name in list(self.nodes) + [GROUP_OUTPUT]:
            column(name)
        rows: dict[int, int] = {}
        where = {}
        for name in [GROUP_INPUT] + list(self.nodes) + [GROUP_OUTPUT]:
            col = depth[name]
            row = rows.get(col, 0)
            rows[col] = row + 1
            where[name] = (col * 220.0, -row * 180.0)
        return where
