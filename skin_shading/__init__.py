"""Skin Shading: fast pre-integrated skin for EEVEE (Yang & Wang; Penner & Borshukov).

Nothing happens at import time: ``register`` adds the property group, the
operators and the panel.  Scripts call the same functions as the operators::

    from skin_shading import apply_skin_material   # or bl_ext.<repo>.skin_shading
    apply_skin_material(bpy.context.active_object, "PRE_INTEGRATED")
"""

from .errors import SkinShadingError

__all__ = ["SkinShadingError", "apply_skin_material", "register", "unregister"]


def apply_skin_material(obj, model="PRE_INTEGRATED", **options):
    """Give ``obj`` the skin material; see ``skin_shading.blender.material.apply_skin_material``."""
    from .blender.material import apply_skin_material as apply

    return apply(obj, model, **options)


def __getattr__(name):
    # Blender's glTF exporter asks each enabled add-on for ``glTF2ExportUserExtension`` (File >
    # Export > glTF 2.0): the skin material's hook, imported only then (see blender/gltf.py).
    if name == "glTF2ExportUserExtension":
        from .blender.gltf import SkinGltfExtension

        return SkinGltfExtension
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _classes():
    from .ui import ops, panel, props

    return (*props.CLASSES, *ops.CLASSES, *panel.CLASSES)


def register():
    import bpy

    from .blender import sync
    from .ui.props import SkinMaterialSettings, SkinShadingSettings

    for cls in _classes():
        bpy.utils.register_class(cls)
    bpy.types.Scene.skin_shading = bpy.props.PointerProperty(type=SkinShadingSettings)
    bpy.types.Material.skin_shading = bpy.props.PointerProperty(type=SkinMaterialSettings)
    sync.register_handler()


def unregister():
    import bpy

    from .blender import sync

    sync.unregister_handler()
    del bpy.types.Material.skin_shading
    del bpy.types.Scene.skin_shading
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
