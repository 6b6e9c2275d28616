"""The bakes read the rest pose by default (blender/pose.py): armatures at rest, shape keys at the basis,
modifiers at their render settings, and every setting touched for it put back."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

SIZE = 32


@pytest.fixture
def scene(bpy_module):
    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    return bpy_module.context.scene


def _settings(**kw):
    from skin_shading.blender.bake import BakeSettings

    kw.setdefault("size", SIZE)
    kw.setdefault("mm_per_unit", 10.0)
    kw.setdefault("maps", ("curvature",))
    return BakeSettings(**kw)


def _cylinder(bpy, name="Tube", rings=24, segments=16, radius=0.5, depth=4.0):
    """A closed cylinder along z from -depth/2 to depth/2, ``rings`` rows of quads (bends smoothly)."""
    verts, faces = [], []
    for i in range(rings + 1):
        z = -depth / 2 + depth * i / rings
        for j in range(segments):
            a = 2 * math.pi * j / segments
            verts.append((radius * math.cos(a), radius * math.sin(a), z))
    for i in range(rings):
        for j in range(segments):
            k, n = i * segments + j, i * segments + (j + 1) % segments
            faces.append((k, n, n + segments, k + segments))
    bottom, top = len(verts), len(verts) + 1
    verts += [(0, 0, -depth / 2), (0, 0, depth / 2)]
    for j in range(segments):
        faces.append((bottom, (j + 1) % segments, j))
        faces.append((top, rings * segments + j, rings * segments + (j + 1) % segments))
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    # UVs that do not overlap: the side unrolled over v < 0.5, the caps as discs above it.
    uv = []
    for face in faces:
        if bottom in face or top in face:
            centre = (0.25, 0.75) if bottom in face else (0.75, 0.75)
            for k in face:
                x, y, _ = verts[k]
                uv.append((centre[0] + 0.4 * x / radius * 0.5, centre[1] + 0.4 * y / radius * 0.5))
        else:
            columns = [k % segments for k in face]
            for k, column in zip(face, columns):
                if column == 0 and max(columns) == segments - 1:
                    column = segments  # the seam: the last quad's far side at u = 1
                uv.append((0.02 + 0.96 * column / segments, 0.02 + 0.46 * (k // segments) / rings))
    layer = mesh.uv_layers.new(name="UVMap")
    layer.data.foreach_set("uv", np.array(uv, dtype=np.float32).ravel())
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _rig(bpy, obj, angle_deg=70.0):
    """An armature of two bones along the cylinder, the upper one rotated ``angle_deg`` about x in its pose,
    bound through vertex groups (smooth weights over the middle) and an Armature modifier."""
    data = bpy.data.armatures.new("Rig")
    rig = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    lower = data.edit_bones.new("Lower")
    lower.head, lower.tail = (0, 0, -2), (0, 0, 0)
    upper = data.edit_bones.new("Upper")
    upper.head, upper.tail, upper.parent = (0, 0, 0), (0, 0, 2), lower
    bpy.ops.object.mode_set(mode="OBJECT")
    z = np.array([v.co.z for v in obj.data.vertices])
    w_upper = np.clip((z + 0.5) / 1.0, 0.0, 1.0)
    groups = {"Lower": obj.vertex_groups.new(name="Lower"), "Upper": obj.vertex_groups.new(name="Upper")}
    for i, w in enumerate(w_upper):
        groups["Upper"].add([i], float(w), "REPLACE")
        groups["Lower"].add([i], float(1.0 - w), "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    bone = rig.pose.bones["Upper"]
    bone.rotation_mode = "XYZ"
    bone.rotation_euler = (math.radians(angle_deg), 0.0, 0.0)
    return rig, mod


def _attribute(obj):
    values = np.empty(len(obj.data.vertices), dtype=np.float32)
    obj.data.attributes["skin_curvature"].data.foreach_get("value", values)
    return values


def _image(bpy, name):
    image = bpy.data.images[name]
    pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    return pixels


def _evaluated_positions(bpy, obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    evaluated.to_mesh_clear()
    return co.reshape(-1, 3)


def test_posed_armature_bakes_the_rest_curvature(scene, bpy_module):
    """A cylinder bent by its armature bakes the curvature of the straight cylinder (the same mesh baked
    without the armature), attribute and texture; EVALUATED bakes the bend."""
    from skin_shading.blender import bake

    bpy = bpy_module
    straight = _cylinder(bpy, "Straight")
    bake.bake(straight, _settings(), scene)
    posed = _cylinder(bpy, "Posed")
    _rig(bpy, posed)
    assert np.ptp(_evaluated_positions(bpy, posed)[:, 1]) > 1.0  # the viewport shows it bent
    result = bake.bake(posed, _settings(), scene)
    assert result.pose == "REST" and any("rest pose" in n and "Armature" in n for n in result.notes)
    assert json.loads(posed[bake.BAKE_KEY])["pose"] == "REST"
    np.testing.assert_allclose(_attribute(posed), _attribute(straight), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(_image(bpy, result.curvature_image), _image(bpy, "Straight Curvature"), atol=1e-6)
    # The viewport's mesh is bent: its curvature differs at the elbow.
    evaluated = bake.bake(posed, _settings(pose="EVALUATED"), scene)
    assert evaluated.pose == "EVALUATED" and json.loads(posed[bake.BAKE_KEY])["pose"] == "EVALUATED"
    difference = np.abs(_attribute(posed) - _attribute(straight))
    assert difference.max() > 0.2 * np.median(_attribute(straight))


def test_shape_key_rest_ignores_it_evaluated_reads_it(scene, bpy_module):
    """A shape key at value 1 that doubles the cylinder's radius: REST bakes the basis (1/5 mm at 10 mm per
    unit), EVALUATED the bulge (1/10 mm)."""
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _cylinder(bpy, rings=8, segments=32)
    obj.shape_key_add(name="Basis")
    bulge = obj.shape_key_add(name="Bulge", from_mix=False)
    co = np.empty(len(bulge.data) * 3)
    bulge.data.foreach_get("co", co)
    co = co.reshape(-1, 3)
    co[:, :2] *= 2.0
    bulge.data.foreach_set("co", co.ravel())
    bulge.value = 1.0
    obj.active_shape_key_index = 1
    settings = dict(curvature_measure="max", smoothing_mm=0.5)
    rest = bake.bake(obj, _settings(**settings), scene)
    side = np.abs(np.array([v.co.z for v in obj.data.vertices])) < 1.5  # the side, away from the caps' rims
    assert np.median(_attribute(obj)[side]) == pytest.approx(1 / 5.0, rel=0.05)
    assert any("shape keys at 'Basis'" in n for n in rest.notes)
    bake.bake(obj, _settings(pose="EVALUATED", **settings), scene)
    assert np.median(_attribute(obj)[side]) == pytest.approx(1 / 10.0, rel=0.05)


def test_subdivision_render_levels(scene, bpy_module):
    """Subdivision at viewport level 0 and render level 2: REST reads the level-2 mesh, EVALUATED level 0."""
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _cylinder(bpy, rings=4, segments=8)
    mod = obj.modifiers.new("Subdivision", "SUBSURF")
    mod.levels, mod.render_levels = 0, 2
    mod.uv_smooth = "NONE"  # the UVs subdivided linearly: no fold at the caps' centres
    hidden = obj.modifiers.new("Render only", "SMOOTH")  # shown in renders, not in the viewport: on
    hidden.show_viewport, hidden.factor, hidden.iterations = False, 0.5, 2
    depsgraph = bpy.context.evaluated_depsgraph_get()
    n_faces = len(obj.data.polygons)
    n_tris = sum(len(p.vertices) == 3 for p in obj.data.polygons)  # the caps' fans: a triangle makes 3 quads
    for pose, faces in (("REST", 16 * (n_faces - n_tris) + 12 * n_tris), ("EVALUATED", n_faces)):
        arrays = bake.mesh_arrays(obj, depsgraph, 10.0, pose=pose)
        try:
            assert len(arrays.mesh.polygons) == faces, pose
            if pose == "REST":
                level2 = arrays.vertices_mm.copy()
        finally:
            arrays.release()
    mod.levels = 2  # the same mesh shown in the viewport, smoothed as the render smooths it
    hidden.show_viewport = True
    arrays = bake.mesh_arrays(obj, bpy.context.evaluated_depsgraph_get(), 10.0, pose="EVALUATED")
    np.testing.assert_allclose(arrays.vertices_mm, level2, atol=1e-6)
    arrays.release()
    mod.levels, hidden.show_viewport = 0, False
    result = bake.bake(obj, _settings(), scene)
    assert any("vertex count" in n for n in result.notes)  # the level-2 mesh: texture only
    assert any("render level 2" in n for n in result.notes)


def _user_settings(obj, rig):
    """Everything the rest pose may touch, as the user left it."""
    import bpy

    return {"pose_position": rig.data.pose_position,
            "bone": tuple(rig.pose.bones["Upper"].rotation_euler),
            "modifiers": [(m.name, m.show_viewport, m.show_render, getattr(m, "levels", None),
                           getattr(m, "render_levels", None)) for m in obj.modifiers],
            "keys": [(k.name, k.value, k.mute) for k in obj.data.shape_keys.key_blocks],
            "active_key": obj.active_shape_key_index, "show_only_shape_key": obj.show_only_shape_key,
            "meshes": sorted(m.name for m in bpy.data.meshes)}


def _everything_posed(bpy):
    """A posed, shape-keyed cylinder with a Subdivision (viewport 1, render 2), a render-only and a
    viewport-only modifier."""
    obj = _cylinder(bpy, rings=8, segments=12)
    rig, _ = _rig(bpy, obj)
    obj.shape_key_add(name="Basis")
    key = obj.shape_key_add(name="Bulge", from_mix=False)
    key.value = 0.7
    for point in key.data:
        point.co.x *= 1.5
    obj.active_shape_key_index = 1
    sub = obj.modifiers.new("Subdivision", "SUBSURF")
    sub.levels, sub.render_levels = 1, 2
    render_only = obj.modifiers.new("Render only", "SMOOTH")
    render_only.show_viewport = False
    viewport_only = obj.modifiers.new("Viewport only", "DISPLACE")
    viewport_only.show_render = False
    return obj, rig


def test_rest_pose_restores_every_setting(scene, bpy_module, monkeypatch):
    """After a REST bake (and after one that fails or is interrupted while the mesh is read) every setting
    the rest pose touched is as the user left it, the viewport's mesh is the posed one again and no
    temporary mesh is left."""
    from skin_shading.blender import bake
    from skin_shading.errors import SkinShadingError

    bpy = bpy_module
    obj, rig = _everything_posed(bpy)
    before, positions = _user_settings(obj, rig), _evaluated_positions(bpy, obj)
    result = bake.bake(obj, _settings(), scene)
    note = next(n for n in result.notes if "rest pose" in n)
    for what in ("Armature", "shape keys at 'Basis'", "'Subdivision' at its render level 2", "'Render only' on",
                 "'Viewport only' off"):
        assert what in note, (what, note)
    assert _user_settings(obj, rig) == before
    np.testing.assert_allclose(_evaluated_positions(bpy, obj), positions, atol=1e-6)

    class Stop(BaseException):
        pass

    for error in (RuntimeError("reading failed"), KeyboardInterrupt(), Stop()):
        def fail(*args, error=error, **kw):  # the last step of reading the rest pose's mesh
            raise error

        monkeypatch.setattr(bake, "MeshArrays", fail)
        with pytest.raises(type(error)):
            bake.bake(obj, _settings(), scene)
        assert _user_settings(obj, rig) == before, type(error)
    monkeypatch.undo()
    # A bake closed half-way (the operator's Esc) and a refused one leave them too.
    steps = bake.bake_steps(obj, _settings(), scene)
    next(steps), next(steps)
    steps.close()
    with pytest.raises(SkinShadingError):
        bake.bake(obj, _settings(pose="T-POSE"), scene)
    assert _user_settings(obj, rig) == before
    np.testing.assert_allclose(_evaluated_positions(bpy, obj), positions, atol=1e-6)


def test_rest_pose_changes_nothing_when_it_is_the_rest_pose(scene, bpy_module):
    """A plain mesh: nothing is touched, no note, the evaluated mesh read as before."""
    from skin_shading.blender import bake, pose

    bpy = bpy_module
    obj = _cylinder(bpy, rings=4, segments=8)
    with pose.rest_pose(obj, bpy.context.evaluated_depsgraph_get()) as changed:
        assert changed == []
    result = bake.bake(obj, _settings(), scene)
    assert not any("rest pose" in n for n in result.notes)


def test_bake_pose_in_the_panel(scene, bpy_module):
    """The scene's Bake Pose reaches the operator's bake."""
    import skin_shading
    from skin_shading.blender import bake

    bpy = bpy_module
    skin_shading.register()
    try:
        obj = _cylinder(bpy, rings=4, segments=8)
        bpy.context.view_layer.objects.active = obj
        settings = scene.skin_shading
        assert settings.bake_pose == "REST"
        settings.bake_size, settings.bake_normals = 32, False
        settings.bake_pose = "EVALUATED"
        assert bpy.ops.skin_shading.bake() == {"FINISHED"}
        assert json.loads(obj[bake.BAKE_KEY])["pose"] == "EVALUATED"
    finally:
        skin_shading.unregister()


def test_undo_never_sees_the_temporary_pose(scene, bpy_module):
    """The bake operator is an undo step: undoing it and redoing it give the user's settings back, never
    the rest pose's temporary ones (they are restored before the step is pushed)."""
    import skin_shading
    from skin_shading.blender import bake

    bpy = bpy_module
    skin_shading.register()
    try:
        obj, rig = _everything_posed(bpy)
        bpy.context.view_layer.objects.active = obj
        scene.skin_shading.bake_size, scene.skin_shading.bake_normals = 32, False
        before = _user_settings(obj, rig)
        bpy.ops.ed.undo_push(message="before the bake")
        assert bpy.ops.skin_shading.bake("EXEC_DEFAULT", True) == {"FINISHED"}  # True: push its undo step
        for step, baked in ((bpy.ops.ed.undo, False), (bpy.ops.ed.redo, True)):
            step()
            obj, rig = bpy.data.objects["Tube"], bpy.data.objects["Rig"]
            assert (bake.BAKE_KEY in obj) == baked  # the step before the bake, then the bake's own
            assert _user_settings(obj, rig) == before, step
    finally:
        skin_shading.unregister()
