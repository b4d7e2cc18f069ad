"""The settings an artist edits, stored in the .blend: Blender properties built from core.schema.

One set of annotations (``WeatherProperties``) is shared by the scene settings that drive the panel, the
record kept on every result object, and the operator itself, so the three can never drift apart; each
property's type, default, range, label and description is its core.schema row (``blender_property``).
The drawing is ui/'s (``ui.settings``), the add-on's preferences ``operators.preferences``'.
"""
from types import SimpleNamespace

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..command.values import settings_from_holder
from ..core import schema
from ..core.settings import DEFAULT_MINERALS, WeatherSettings
from .mesh_io import is_mask_attribute


def mask_names(_self, context, edit_text):
    """Vertex groups and point float or colour attributes of the active object, for the Mask field."""
    obj = getattr(context, "active_object", None)
    if obj is None or obj.type != 'MESH':
        return []
    names = [(g.name, "Vertex group") for g in obj.vertex_groups]
    names += [(a.name, "Point attribute") for a in obj.data.attributes
              if is_mask_attribute(a) and not a.name.startswith(".")]
    text = edit_text.lower()
    return [n for n in names if text in n[0].lower()]


def exposure_objects(_self, context, edit_text):
    """The scene's objects, for the Weather Object field."""
    text = edit_text.lower()
    return [(o.name, o.type.title()) for o in context.scene.objects if text in o.name.lower()]


# The search callbacks a schema row names (Setting.search), with their search options.
SEARCHES = {"mask_names": (mask_names, {'SUGGESTION', 'SORT'}), "exposure_objects": (exposure_objects, None)}
PROPERTY_TYPES = {schema.INT: IntProperty, schema.FLOAT: FloatProperty, schema.BOOL: BoolProperty,
                  schema.ENUM: EnumProperty, schema.STRING: StringProperty, schema.VECTOR: FloatVectorProperty}


# Who hears that a setting changed on a holder (operators.live, which follows live results): set by its
# register (operators.live imports this module, so it cannot be imported here).
_on_change = None


def set_change_listener(listener) -> None:
    """`listener(holder)` is called whenever a weathering setting or a mineral row changes (None: nobody)."""
    global _on_change
    _on_change = listener


def _changed(self, _context):
    if _on_change is not None:
        _on_change(self)


def blender_property(setting: schema.Setting, collection_type=None, *, clamped=True, update=False):
    """The bpy.props property of one schema setting (a CollectionProperty of `collection_type` for a table);
    with clamped False without its hard range; with update, a change is told to the change listener."""
    keywords = {"name": setting.label, "description": setting.description}
    if setting.type == schema.COLLECTION:
        return CollectionProperty(type=collection_type, **keywords)
    if setting.type == schema.OBJECT:
        return PointerProperty(type=bpy.types.Object, **keywords)
    if update:
        keywords["update"] = _changed
    keywords["default"] = setting.default
    for key in ("min", "max", "soft_min", "soft_max", "precision"):
        if getattr(setting, key) is not None:
            keywords[key] = getattr(setting, key)
    if not clamped:  # the slider keeps the hard range where it has no soft one
        for hard, soft in (("min", "soft_min"), ("max", "soft_max")):
            if hard in keywords:
                keywords.setdefault(soft, keywords.pop(hard))
    for key in ("subtype", "unit"):
        if getattr(setting, key):
            keywords[key] = getattr(setting, key)
    if setting.type == schema.VECTOR:
        keywords["size"] = setting.size
    if setting.type == schema.ENUM:
        keywords["items"] = tuple((c.id, c.label, c.description) for c in setting.items)
    if setting.search:
        function, search_options = SEARCHES[setting.search]
        keywords["search"] = function
        if search_options:
            keywords["search_options"] = search_options
    if setting.hidden:
        keywords["options"] = {'HIDDEN'}
    return PROPERTY_TYPES[setting.type](**keywords)


def annotations(settings, collection_type=None, *, update=False) -> dict:
    """A property group's annotations: one property per schema setting."""
    return {s.name: blender_property(s, collection_type, update=update) for s in settings}


class STONE_WEATHERING_PG_mineral(bpy.types.PropertyGroup):
    """One row of the mineral table: which material values it covers and how easily it erodes."""

    __annotations__ = annotations(schema.MINERAL, update=True)


class WeatherProperties:
    """Annotations shared by the scene settings, the result record and the operator."""

    __annotations__ = annotations(schema.WEATHER, STONE_WEATHERING_PG_mineral, update=True)


class OperatorProperties(WeatherProperties):
    """WeatherProperties as the operator declares them. What the schema marks ``refused_not_clamped`` (the
    resolution) has no hard range here: Blender would clamp a script's ``resolution=100000`` to 2048 without
    a word and start a 2048³ job, where ``core.settings.check_settings`` refuses it naming the range, as the
    file command does. The slider keeps the panel's range."""

    __annotations__ = {s.name: blender_property(s, clamped=False, update=True) for s in schema.WEATHER
                       if s.refused_not_clamped}


# Everything the operator may take from the scene when the caller did not set it, in a stable order.
SETTING_NAMES = schema.WEATHER_NAMES
MINERAL_FIELDS = schema.MINERAL_FIELDS


class STONE_WEATHERING_PG_settings(WeatherProperties, bpy.types.PropertyGroup):
    """Scene settings that drive the panel (and, on a result object, what made it)."""

    __annotations__ = annotations(schema.SCENE)


def weather_settings(props, images=None) -> WeatherSettings:
    """The core settings a holder of WeatherProperties (operator, scene or object record) describes."""
    return settings_from_holder(props, images)


def copy_settings(source, target, names=SETTING_NAMES, *, only_unset=False):
    """Copy settings between any two holders of WeatherProperties (scene, object record, operator).

    With only_unset the target keeps what its caller set explicitly (operator properties).
    """
    for name in names:
        if only_unset and target.properties.is_property_set(name):
            continue
        if name == "minerals":
            copy_minerals(source.minerals, target.minerals)
        else:
            setattr(target, name, getattr(source, name))


def settings_holder(base, **overrides):
    """A plain copy of the settings a WeatherProperties holder (e.g. the scene's) has, with `overrides`
    (operator property names; minerals as dicts of MINERAL_FIELDS) on top, for scripts that weather
    without changing the scene's settings."""
    unknown = sorted(set(overrides) - set(SETTING_NAMES))
    if unknown:
        raise TypeError(f"unknown weathering settings {unknown}; known: {', '.join(SETTING_NAMES)}")
    values = {name: plain_value(getattr(base, name)) for name in SETTING_NAMES if name != "minerals"}
    values["minerals"] = [SimpleNamespace(**{f: plain_value(getattr(m, f)) for f in MINERAL_FIELDS})
                          for m in base.minerals]
    for name, value in overrides.items():
        values[name] = [SimpleNamespace(**row) for row in value] if name == "minerals" else value
    return SimpleNamespace(**values)


def copy_minerals(source, target):
    """Replace the mineral table `target` by a copy of `source`'s rows."""
    rows = [{f: plain_value(getattr(m, f)) for f in MINERAL_FIELDS} for m in source]
    target.clear()
    for row in rows:
        item = target.add()
        for f, value in row.items():
            setattr(item, f, value)


def fill_minerals(collection, specs=DEFAULT_MINERALS):
    """Fill a mineral table with `specs` (core.settings.MineralSpec rows; the default table)."""
    collection.clear()
    for spec in specs:
        item = collection.add()
        for f in MINERAL_FIELDS:
            setattr(item, f, getattr(spec, f))


def plain_value(value):
    """A property's value that outlives its owner (vectors as tuples)."""
    # Vector properties come back as bpy_prop_array views that die with their owner.
    return tuple(value) if hasattr(value, "__len__") and not isinstance(value, str) else value


@bpy.app.handlers.persistent
def _fill_default_minerals(*_args):
    # A fresh scene has an empty table; show the defaults the operator would use anyway.
    for scene in bpy.data.scenes:
        settings = scene.stone_weathering
        if len(settings.minerals) == 0 and not scene.library:
            fill_minerals(settings.minerals)


classes = (
    STONE_WEATHERING_PG_mineral,
    STONE_WEATHERING_PG_settings,
)


def register():
    bpy.types.Scene.stone_weathering = PointerProperty(
        type=STONE_WEATHERING_PG_settings, name="Stone Weathering",
        description="Stone Weathering settings used by the Weathering panel",
    )
    bpy.types.Object.stone_weathering = PointerProperty(
        type=STONE_WEATHERING_PG_settings, name="Stone Weathering",
        description="The settings that made this weathered object",
    )
    bpy.app.handlers.load_post.append(_fill_default_minerals)
    # Enabling mid-session: fill the open file's table once the UI runs (data is off limits during register).
    bpy.app.timers.register(_fill_default_minerals, first_interval=0.0)


def unregister():
    if bpy.app.timers.is_registered(_fill_default_minerals):
        bpy.app.timers.unregister(_fill_default_minerals)
    if _fill_default_minerals in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_fill_default_minerals)
    del bpy.types.Object.stone_weathering
    del bpy.types.Scene.stone_weathering
