"""The settings an artist edits, stored in the .blend.

One set of annotations (``WeatherProperties``) is shared by the scene settings that drive the panel, the
record kept on every result object, and the operator itself, so the three can never drift apart.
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

from ..command import options
from ..core.settings import DEFAULT_MINERALS, MAX_RESOLUTION, MIN_RESOLUTION, WeatherSettings
from .mesh_io import is_mask_attribute

# AddonPreferences must be keyed by the add-on's own package, which is one level above this module.
ADDON_PACKAGE = __package__.rpartition(".")[0]

MODES = (
    ('MORPHOLOGICAL', "Morphological", "The paper's operator: an opening with a stochastic ball per mineral, "
                                       "Radius and Iterations"),
    ('SPHEROIDAL', "Spheroidal", "Rounds convex places first (Jones et al. 2010): edges and corners wear, "
                                 "blocks turn into boulders; Steps and Bubble Radius"),
    ('CAVERNOUS', "Cavernous", "Deepens what is already hollow (Jones et al. 2010): tafoni and honeycombs; "
                               "Steps and Bubble Radius"),
)
HOLLOWS = (
    ('NONE', "None", "The plain stone material"),
    ('DARKEN', "Darken", "Darken the places a large ball of air cannot reach (dirt, soot)"),
    ('MOSS', "Moss", "Grow moss in the places a large ball of air cannot reach"),
)


def _mask_names(_self, context, edit_text):
    """Vertex groups and point float or colour attributes of the active object, for the Mask field."""
    obj = getattr(context, "active_object", None)
    if obj is None or obj.type != 'MESH':
        return []
    names = [(g.name, "Vertex group") for g in obj.vertex_groups]
    names += [(a.name, "Point attribute") for a in obj.data.attributes
              if is_mask_attribute(a) and not a.name.startswith(".")]
    text = edit_text.lower()
    return [n for n in names if text in n[0].lower()]


def _exposure_objects(_self, context, edit_text):
    text = edit_text.lower()
    return [(o.name, o.type.title()) for o in context.scene.objects if text in o.name.lower()]


MATERIAL_KINDS = (
    ('GRAINS', "Grains", "Voronoi mineral grains, like sandstone or granite"),
    ('STRATA', "Strata", "Layers of different hardness, like limestone or slate"),
    ('BRICKS', "Bricks", "Bricks in running bond with softer mortar joints"),
    ('NOISE', "Noise", "Smooth fractal noise, like marble veining"),
    ('IMAGE_STACK', "Image Stack", "Slices from a folder of images stacked along Z over the object"),
)


class STONE_WEATHERING_PG_mineral(bpy.types.PropertyGroup):
    """One row of the mineral table: which material values it covers and how easily it erodes."""

    name: StringProperty(name="Name", description="Name of this mineral, shown in the list", default="mineral")
    lower: FloatProperty(
        name="From",
        description="Lowest material value (inclusive) that belongs to this mineral; intervals must tile 0–1",
        default=0.0, min=0.0, max=1.0, precision=3,
    )
    upper: FloatProperty(
        name="To",
        description="Highest material value (exclusive) that belongs to this mineral; intervals must tile 0–1",
        default=1.0, min=0.0, max=1.0, precision=3,
    )
    radius_scale: FloatProperty(
        name="Radius ×",
        description="Erosion radius of this mineral relative to the averaged radius: "
                    "above 1 erodes faster (fragile), below 1 resists (hard)",
        default=1.0, min=0.0, soft_max=4.0, max=100.0,
    )
    spread_scale: FloatProperty(
        name="Spread ×",
        description="Random perturbation of this mineral's radius, relative to the averaged radius",
        default=0.33, min=0.0, soft_max=2.0, max=100.0,
    )
    colour: FloatVectorProperty(
        name="Colour",
        description="Colour of this mineral in the result's colour attribute",
        subtype='COLOR', size=3, min=0.0, max=1.0, default=(0.5, 0.5, 0.5),
    )


def _resolution(**hard_range):
    return IntProperty(
        name="Resolution",
        description="Voxels along the object's longest axis. Memory and time grow with its cube",
        default=128, soft_min=MIN_RESOLUTION, soft_max=512, **hard_range,
    )


class WeatherProperties:
    """Annotations shared by the scene settings, the result record and the operator."""

    resolution: _resolution(min=MIN_RESOLUTION, max=MAX_RESOLUTION)
    radius: FloatProperty(
        name="Radius",
        description="Averaged erosion radius in voxels (the size of the structuring element). "
                    "0 means no erosion: the result is the voxelised, remeshed original",
        default=4.0, min=0.0, soft_max=32.0, max=512.0,
    )
    iterations: IntProperty(
        name="Iterations",
        description="How many times the weathering operator is applied; more rounds the stone further",
        default=1, min=1, soft_max=8, max=64,
    )
    seed: IntProperty(
        name="Seed",
        description="Random seed; the same seed gives the same weathering",
        default=0, min=0,
    )
    keep_original: BoolProperty(
        name="Keep Original",
        description="Create a new object \"<name>_weathered\" and leave the original untouched. "
                    "When off, the original object's mesh is replaced (its modifiers are baked in)",
        default=True,
    )
    material_source: EnumProperty(
        name="Material",
        description="Where the minerals sit inside the stone",
        items=MATERIAL_KINDS, default='GRAINS',
    )
    scale: FloatProperty(
        name="Feature Size",
        description="Size of grains, thickness of strata or size of noise features, in world units",
        default=0.08, min=1e-6, soft_max=10.0, subtype='DISTANCE', unit='LENGTH',
    )
    normal: FloatVectorProperty(
        name="Layer Normal",
        description="Direction across the strata (perpendicular to the bedding planes)",
        default=(0.0, 0.0, 1.0), size=3, subtype='DIRECTION',
    )
    jitter: FloatProperty(
        name="Jitter",
        description="How irregular the strata are, as a fraction of their thickness",
        default=0.3, min=0.0, soft_max=1.0, max=10.0,
    )
    brick_size: FloatVectorProperty(
        name="Brick Size",
        description="Length, depth and height of one brick, in world units",
        default=(0.4, 0.2, 0.15), size=3, min=1e-6, subtype='XYZ_LENGTH', unit='LENGTH',
    )
    mortar: FloatProperty(
        name="Mortar",
        description="Width of the mortar joints between bricks, in world units",
        default=0.03, min=0.0, soft_max=0.2, subtype='DISTANCE', unit='LENGTH',
    )
    bond_offset: FloatProperty(
        name="Bond Offset",
        description="Shift of each course of bricks, as a fraction of a brick length (0.5 = running bond)",
        default=0.5, min=0.0, max=1.0,
    )
    octaves: IntProperty(
        name="Octaves",
        description="Layers of detail in the noise",
        default=4, min=1, max=12,
    )
    image_folder: StringProperty(
        name="Image Folder",
        description="Folder of slice images, loaded in name order and stacked along Z over the object",
        default="", subtype='DIR_PATH',
    )
    permute: BoolProperty(
        name="Permute Pixels",
        description="Randomly permute each slice's pixels (the paper's way to avoid repeating slices)",
        default=False,
    )
    interpolate: BoolProperty(
        name="Interpolate Slices",
        description="Blend the two nearest slices along Z instead of taking the nearest one",
        default=False,
    )
    minerals: CollectionProperty(
        type=STONE_WEATHERING_PG_mineral,
        name="Minerals",
        description="Mineral table: value intervals, erosion radii and colours. Empty uses the defaults",
    )
    auto_correlation: BoolProperty(
        name="Auto Correlation",
        description="Size the random perturbation's blobs after the material's feature size",
        default=True,
    )
    correlation_length: FloatProperty(
        name="Correlation",
        description="Size of the random perturbation's blobs in voxels; 0 varies independently per voxel",
        default=2.0, min=0.0, soft_max=32.0,
    )
    smoothing: FloatProperty(
        name="Smoothing",
        description="Gaussian smoothing of the weathered surface in voxels; 0 keeps the voxel steps",
        default=1.0, min=0.0, soft_max=4.0, max=32.0,
    )
    drop_fragments: FloatProperty(
        name="Drop Fragments",
        description="Remove pieces that broke off and hold less than this share of the stone they came "
                    "from (0 keeps every floating piece, as the paper's operator does)",
        default=0.01, min=0.0, max=1.0, soft_max=0.1, subtype='FACTOR',
    )
    target_faces: IntProperty(
        name="Target Faces",
        description="Reduce the result to about this many faces (Decimate, collapse); 0 keeps every face",
        default=0, min=0,
    )
    mode: EnumProperty(
        name="Mode", description="How the stone wears", items=MODES, default='MORPHOLOGICAL',
    )
    steps: IntProperty(
        name="Steps",
        description="Steps of spheroidal or cavernous weathering; each can wear at most one voxel layer",
        default=30, min=0, soft_max=200, max=10000,
    )
    bubble_radius: FloatProperty(
        name="Bubble Radius",
        description="Radius in voxels of the ball that measures how convex or hollow each place is: "
                    "features about its size are what rounds or deepens",
        default=4.0, min=1.0, soft_max=16.0, max=128.0,
    )
    mask: StringProperty(
        name="Mask",
        description="Weather only where this vertex group or point attribute is painted (weight 1: fully, "
                    "0: not at all; colours count by their brightness). Empty weathers everywhere",
        default="", search=_mask_names, search_options={'SUGGESTION', 'SORT'},
    )
    invert_mask: BoolProperty(
        name="Invert Mask", description="Weather where the mask is not painted instead", default=False,
    )
    exposure_strength: FloatProperty(
        name="Exposure",
        description="How much rain and wind decide: 0 weathers every surface alike, 1 weathers each as much "
                    "as it faces the weather and is not sheltered by the rest of the stone",
        default=0.0, min=0.0, max=1.0, subtype='FACTOR',
    )
    exposure_direction: FloatVectorProperty(
        name="Weather From",
        description="World direction the rain and wind come from; (0, 0, 1) is rain from above",
        default=(0.0, 0.0, 1.0), size=3, subtype='DIRECTION',
    )
    exposure_object: StringProperty(
        name="Weather Object",
        description="An object whose -Z axis points the way the weather goes (a Sun lamp, an Empty); "
                    "overrides Weather From",
        default="", search=_exposure_objects,
    )
    accessibility: BoolProperty(
        name="Accessibility",
        description="Give each result vertex an \"accessibility\" attribute: the radius of the largest ball "
                    "of air that touches the surface there (small in cracks and hollows), for moss and dirt",
        default=False,
    )
    hollows: EnumProperty(
        name="Hollows",
        description="What the StoneWeathering material does where the accessibility is small (turns "
                    "Accessibility on). Needs Materials: Minerals when the source has materials of its own",
        items=HOLLOWS, default='NONE',
    )
    materials: EnumProperty(
        name="Materials",
        description="The result's materials. Its UV maps and point attributes always come from the source",
        items=(
            ('SOURCE', "Source", "Keep the source's material slots, each face taking the material of the "
                                 "nearest source face (StoneWeathering when the source has no material)"),
            ('MINERALS', "Minerals", "The StoneWeathering material, coloured by mineral"),
        ),
        default='SOURCE',
    )
    sequence: BoolProperty(
        name="Aging Sequence",
        description="Make every iteration a separate object in a collection \"<name>_aging\", each visible "
                    "only on its own frame, so scrubbing the timeline ages the stone (one weathering pass)",
        default=False,
    )


class OperatorProperties(WeatherProperties):
    """WeatherProperties as the operator declares them. Its resolution has no hard range: Blender would
    clamp a script's ``resolution=100000`` to 2048 without a word and start a 2048³ job, where
    ``core.settings.check_settings`` refuses it naming the range, as the file command does. The slider
    keeps the panel's range."""

    resolution: _resolution()


# The fields each material kind uses, for the panel and the redo panel.
MATERIAL_FIELDS = {
    'GRAINS': ("scale",),
    'STRATA': ("scale", "normal", "jitter"),
    'BRICKS': ("brick_size", "mortar", "bond_offset"),
    'NOISE': ("scale", "octaves"),
    'IMAGE_STACK': ("image_folder", "permute", "interpolate"),
}

# The sidebar (ui/) and the operator's redo panel both draw the settings. The drawing lives here, beside the
# annotations, because dependencies point ui → operators: the panel may import from operators, the operator
# must not import from ui. One function keeps the two panels from drifting apart.
JOB_SETTINGS = ("resolution", "mode")
MODE_SETTINGS = {'MORPHOLOGICAL': ("radius", "iterations"), 'SPHEROIDAL': ("steps", "bubble_radius"),
                 'CAVERNOUS': ("steps", "bubble_radius")}
OUTPUT_SETTINGS = ("keep_original", "materials", "sequence", "smoothing", "drop_fragments", "target_faces",
                   "accessibility", "hollows")


def draw_settings(layout, holder, *, after_job=None, minerals=None):
    """Draw a WeatherProperties holder's settings (draw only). `after_job(layout)` and `minerals(layout)`
    add what only the sidebar has: the estimate under the job settings and the mineral table."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    col = layout.column()
    for name in (*JOB_SETTINGS, *MODE_SETTINGS[holder.mode], "seed"):
        col.prop(holder, name)
    if after_job is not None:
        after_job(layout)

    header, body = layout.panel("stone_weathering_direct", default_closed=True)
    header.label(text="Where")
    if body:
        row = body.row(align=True)
        row.prop(holder, "mask", icon='GROUP_VERTEX')
        row.prop(holder, "invert_mask", text="", icon='ARROW_LEFTRIGHT')
        body.prop(holder, "exposure_strength")
        sub = body.column()
        sub.active = holder.exposure_strength > 0
        sub.prop(holder, "exposure_object", icon='LIGHT_SUN')
        row = sub.row()
        row.active = not holder.exposure_object
        row.prop(holder, "exposure_direction")

    header, body = layout.panel("stone_weathering_material", default_closed=False)
    header.label(text="Material")
    if body:
        body.prop(holder, "material_source")
        for name in MATERIAL_FIELDS[holder.material_source]:
            body.prop(holder, name)

    if minerals is not None:
        header, body = layout.panel("stone_weathering_minerals", default_closed=False)
        header.label(text="Minerals")
        if body:
            minerals(body)

    header, body = layout.panel("stone_weathering_output", default_closed=True)
    header.label(text="Output")
    if body:
        for name in OUTPUT_SETTINGS:
            body.prop(holder, name)
        body.prop(holder, "auto_correlation")
        sub = body.row()
        sub.active = not holder.auto_correlation
        sub.prop(holder, "correlation_length")


# Everything the operator may take from the scene when the caller did not set it, in a stable order.
SETTING_NAMES = tuple(WeatherProperties.__annotations__)
MINERAL_FIELDS = ("name", "lower", "upper", "radius_scale", "spread_scale", "colour")


class STONE_WEATHERING_PG_settings(WeatherProperties, bpy.types.PropertyGroup):
    """Scene settings that drive the panel (and, on a result object, what made it)."""

    active_mineral_index: IntProperty(
        name="Active Mineral", description="Mineral selected in the list", default=0, min=0,
        options={'HIDDEN'},
    )
    source: StringProperty(
        name="Weathered From",
        description="Name of the object this result was made from (empty on the scene settings)",
        default="",
    )


class STONE_WEATHERING_preferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    memory_limit: FloatProperty(
        name="Memory Limit (MiB)",
        description="Refuse jobs whose estimated peak memory exceeds this (or the memory available now, "
                    "if less); 0 uses the memory available now",
        default=0.0, min=0.0,
    )
    cluster_address: StringProperty(
        name="Cluster Address",
        description="A Dask scheduler (tcp://host:8786) whose workers weather the tiles of a job too big for "
                    "this machine; needs the distributed package in Blender's Python. Empty: tiles run here",
        default="",
    )

    def draw(self, _context):
        self.layout.prop(self, "memory_limit")
        self.layout.prop(self, "cluster_address")


def weather_settings(props, images=None) -> WeatherSettings:
    """The core settings a holder of WeatherProperties (operator, scene or object record) describes."""
    return options.settings_from_holder(props, images)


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
    rows = [{f: plain_value(getattr(m, f)) for f in MINERAL_FIELDS} for m in source]
    target.clear()
    for row in rows:
        item = target.add()
        for f, value in row.items():
            setattr(item, f, value)


def fill_minerals(collection, specs=DEFAULT_MINERALS):
    collection.clear()
    for spec in specs:
        item = collection.add()
        item.name = spec.name
        item.lower = spec.lower
        item.upper = spec.upper
        item.radius_scale = spec.radius_scale
        item.spread_scale = spec.spread_scale
        item.colour = spec.colour


def plain_value(value):
    # Vector properties come back as bpy_prop_array views that die with their owner.
    return tuple(value) if hasattr(value, "__len__") and not isinstance(value, str) else value


def preferences(context=None):
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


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
    STONE_WEATHERING_preferences,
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
