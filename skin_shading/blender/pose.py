"""The mesh a bake reads: the rest pose (the default) or the viewport's evaluated mesh.

A character is baked as modelled, not as it happens to be posed in the open file: ``rest_pose`` is a
context manager that, for as long as the mesh is read, evaluates ``obj``

- with its Armature modifiers off (an armature at rest deforms nothing, so off is the rest pose,
  and other objects bound to the same armature are left alone),
- with its shape keys at the basis (``show_only_shape_key`` on the reference key: drivers on the
  keys' values cannot bring them back, as they could if the values were zeroed),
- with its other modifiers as a render sees them: those shown in renders but not in the viewport on,
  those not shown in renders off, Subdivision Surface and Multiresolution at their render levels.

Every setting it changes is recorded before it is changed and put back in a ``finally`` (each on its
own, so that one failing to restore cannot keep the others from it), whatever ends the block: an
exception, a KeyboardInterrupt, a bake generator closed half-way.  The depsgraph is re-evaluated
after the change and again after the restore.  Nothing pushes an undo step in between (the bake
operator's undo step is pushed when it finishes, after the restore), so undo never sees the
temporary state.

Re-evaluating the depsgraph frees an evaluated object's ``to_mesh()`` copy, so when something was
changed the mesh is copied out with ``bpy.data.meshes.new_from_object`` (a temporary datablock with
no users, removed again by ``TemporaryMesh.to_mesh_clear``).
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager

import bpy

from ..errors import SkinShadingError

#: What a bake reads: the rest pose (armatures at rest, shape keys at the basis, modifiers at their
#: render settings) or the viewport's evaluated mesh (pose, shape keys and viewport levels as shown).
POSES = ("REST", "EVALUATED")
DEFAULT_POSE = "REST"

#: Modifiers left alone: they do not shape the surface a bake reads (a particle system's own
#: visibility toggles its particles, and switching them can reset a simulation's cache).
_UNTOUCHED = {"PARTICLE_SYSTEM"}
#: Modifiers whose viewport level is ``levels`` and whose render level is ``render_levels``.
_LEVELLED = {"SUBSURF", "MULTIRES"}


class TemporaryMesh:
    """A mesh copied out of an evaluated object (``new_from_object``); behaves as the owner of a
    ``to_mesh()`` result for ``MeshArrays.release``: ``to_mesh_clear`` removes the datablock."""

    def __init__(self, mesh):
        self.mesh = mesh

    @classmethod
    def copy_of(cls, evaluated, depsgraph):
        """The evaluated mesh of ``evaluated`` (an object of ``depsgraph``) as a temporary datablock."""
        return cls(bpy.data.meshes.new_from_object(evaluated, depsgraph=depsgraph))

    def to_mesh_clear(self):
        mesh, self.mesh = self.mesh, None
        if mesh is not None:
            try:
                bpy.data.meshes.remove(mesh)
            except ReferenceError:  # already gone (the file was reloaded)
                pass


def _plan(obj):
    """[(owner, attribute, rest value, label)] of the settings to change for the rest pose (only those
    that differ from it now)."""
    changes = []
    for mod in obj.modifiers:
        if mod.type in _UNTOUCHED:
            continue
        if mod.type == "ARMATURE":
            if mod.show_viewport:
                changes.append((mod, "show_viewport", False, f"armature modifier '{mod.name}' off"))
            continue
        if mod.show_viewport != mod.show_render:
            changes.append((mod, "show_viewport", mod.show_render,
                            f"'{mod.name}' {'on' if mod.show_render else 'off'} (as in renders)"))
        if mod.type in _LEVELLED and mod.show_render and mod.levels != mod.render_levels:
            changes.append((mod, "levels", mod.render_levels, f"'{mod.name}' at its render level {mod.render_levels}"))
    keys = obj.data.shape_keys if obj.type == "MESH" else None
    if keys is not None and len(keys.key_blocks) > 1:
        basis = keys.reference_key
        index = list(keys.key_blocks).index(basis) if basis is not None else 0
        label = f"shape keys at '{keys.key_blocks[index].name}'"
        if not obj.show_only_shape_key or obj.active_shape_key_index != index:
            # The index first: with the lock already on, the basis is then shown from the first update.
            if obj.active_shape_key_index != index:
                changes.append((obj, "active_shape_key_index", index, label))
            if not obj.show_only_shape_key:
                changes.append((obj, "show_only_shape_key", True, label))
    return changes


def _update(depsgraph):
    """Re-evaluate what the changes tagged (setting the properties through RNA tags the object)."""
    depsgraph.update()


@contextmanager
def rest_pose(obj, depsgraph):
    """Evaluate ``obj`` in its rest pose inside the block (see the module docstring); yields the list
    of what was changed, as short phrases (empty: the evaluated mesh already is the rest pose)."""
    planned = _plan(obj)
    done = []  # (owner, attribute, the user's value)
    finished = False
    try:
        for owner, attribute, value, _ in planned:
            before = getattr(owner, attribute)
            try:
                setattr(owner, attribute, value)
            except (AttributeError, TypeError, RuntimeError) as ex:  # e.g. linked, non-overridable data
                raise SkinShadingError(
                    f"cannot evaluate '{obj.name}' in its rest pose ({ex}): bake the evaluated pose instead") from ex
            done.append((owner, attribute, before))
        if done:
            _update(depsgraph)
        yield list(dict.fromkeys(label for *_, label in planned))
        finished = True
    finally:
        failed = []
        for owner, attribute, before in reversed(done):
            try:
                if getattr(owner, attribute) != before:
                    setattr(owner, attribute, before)
            except Exception as ex:  # keep restoring the others; report it below
                failed.append(f"{attribute} ({ex})")
        if done:
            _update(depsgraph)
        if failed:
            message = f"could not restore {', '.join(failed)} on '{obj.name}' after reading its rest pose"
            if finished:
                raise SkinShadingError(message)
            warnings.warn(message, RuntimeWarning, stacklevel=2)  # another exception is on its way out


def rest_pose_note(changes) -> str | None:
    """The bake's note on what the rest pose changed, or None."""
    if not changes:
        return None
    return f"baked the rest pose: {', '.join(changes)} (pose EVALUATED reads the viewport's mesh)"
