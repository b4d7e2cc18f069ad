"""The operators' poll checks: each returns whether the operator can run and, when not, says why in the
tooltip (``cls.poll_message_set``), as Node Wrangler's ``nw_check_*`` do. A poll is these checks joined."""
import bpy

from .inputs import selected_meshes


def idle(cls, running, message: str) -> bool:
    """False, saying `message`, while `running` (the job or bake an interactive operator runs) is not None."""
    if running is not None:
        cls.poll_message_set(message)
        return False
    return True


def no_bake_job(cls, message: str) -> bool:
    """False, saying `message`, while Blender runs a bake job (a bake onto the original, or the artist's own):
    it holds the scene until it ends."""
    if bpy.app.is_job_running('OBJECT_BAKE'):
        cls.poll_message_set(message)
        return False
    return True


def object_mode(cls, context, to: str) -> bool:
    """False in any mode but Object Mode, saying "Switch to Object Mode to <to>"."""
    if context.mode != 'OBJECT':
        cls.poll_message_set(f"Switch to Object Mode to {to}")
        return False
    return True


def selected_mesh(cls, context) -> bool:
    """False when no mesh object is selected."""
    if not selected_meshes(context):
        cls.poll_message_set("Select one or more mesh objects to weather")
        return False
    return True


def active_result(cls, context, message: str) -> bool:
    """False, saying `message`, unless the active object is a result Weather Stone made (it records its
    source)."""
    obj = context.active_object
    if obj is None or not obj.stone_weathering.source:
        cls.poll_message_set(message)
        return False
    return True
