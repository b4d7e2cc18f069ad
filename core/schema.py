"""One schema for every setting: type, default, range, label, description, panel section, preset and option.

Everything else reads it: ``operators/properties.py`` builds Blender's property groups from it, ``core.settings``
takes the engine's defaults and limits from it, ``command/`` builds the file command's options, defaults and
ranges, the preset writer asks it which settings a preset sets and ``scripts/make_settings_doc.py`` writes
docs/settings.md. Adding a setting is a row here and the code that uses it, nothing else.

Plain Python (no numpy, no Blender): Blender's start-up reads it. Values are as an artist sees them in
the operator's properties: enum identifiers in upper case, floats as written (Blender stores them in single
precision; ``command.values`` rounds them as it does).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

# Types of a setting.
INT, FLOAT, BOOL, ENUM, STRING, VECTOR, COLLECTION = "int", "float", "bool", "enum", "string", "vector", "collection"
OBJECT = "object"  # a pointer to a Blender object (a live result's source): follows renames, saved in the file

# How the file command takes a setting.
OPTION = "option"              # --name-with-dashes (the Blender path and the trimesh path alike)
BLENDER_ONLY = "blender"       # names Blender data (a vertex group, an object): refused without Blender
NOT_AN_OPTION = "none"         # no option: the command decides it itself (see Setting.note)
COMMAND_ONLY = "command"       # an option but no operator property: how a job is split, not what it makes

# The panel's sections, in the order the sidebar shows them (``hidden``: no widget of its own).
SECTIONS = {
    "job": "Job (top of the panel)",
    "where": "Where",
    "material": "Material",
    "minerals": "Minerals",
    "output": "Output",
    "record": "Made from … (on a result)",
    "bake": "Bake onto Original (its redo panel)",
    "preferences": "Add-on preferences",
    "hidden": "not drawn",
}


@dataclass(frozen=True)
class Choice:
    """One item of an enum setting: Blender's (identifier, name, description)."""

    id: str
    label: str
    description: str


@dataclass(frozen=True)
class Setting:
    """One setting. ``min``/``max`` are the hard limits (None: the type's own), ``soft_min``/``soft_max``
    the slider's. ``shown_for`` limits the panel to some values of another setting, e.g.
    ``("material_source", ("STRATA",))``. ``command`` says how the file command takes it (OPTION,
    BLENDER_ONLY, NOT_AN_OPTION, COMMAND_ONLY; ``note`` says why when it is no option); ``option`` is its
    option (``--`` + the name with dashes unless given), ``aliases`` older option names that keep working,
    ``help`` the option's short help (the description otherwise). ``search`` names the Blender search
    callback operators/properties.py supplies; ``hidden`` hides the property from Blender's UI."""

    name: str
    type: str
    default: object
    label: str
    description: str
    section: str
    min: Optional[float] = None
    max: Optional[float] = None
    soft_min: Optional[float] = None
    soft_max: Optional[float] = None
    size: int = 0
    items: tuple = ()
    subtype: str = ""
    unit: str = ""
    precision: Optional[int] = None
    shown_for: Optional[tuple] = None
    preset: bool = False
    command: str = OPTION
    option: str = ""
    aliases: tuple = ()
    help: str = ""
    metavar: object = None
    note: str = ""
    search: str = ""
    hidden: bool = False
    # The operator's property declares no hard range: a value outside it is refused by core.settings'
    # check with a message rather than clamped by Blender without a word (the scene's keeps the range).
    refused_not_clamped: bool = False

    @property
    def flag(self) -> str:
        """The file command's option for this setting ('' when it has none)."""
        if self.command not in (OPTION, COMMAND_ONLY):
            return ""
        return self.option or "--" + self.name.replace("_", "-")

    @property
    def ids(self) -> tuple:
        """An enum's identifiers, in order."""
        return tuple(c.id for c in self.items)


MORPHOLOGICAL_ONLY = ("mode", ("MORPHOLOGICAL",))
TAFONI_ONLY = ("mode", ("SPHEROIDAL", "CAVERNOUS"))


def _material(*kinds):
    return ("material_source", kinds)


# The operator's properties, which are also the scene's settings and each result's record
# (operators.properties.WeatherProperties), in the order the presets write them.
WEATHER = (
    Setting("resolution", INT, 128, "Resolution",
            "Voxels along the object's longest axis. Memory and time grow with its cube",
            "job", min=8, soft_max=512, max=2048, refused_not_clamped=True,
            help="voxels along each object's longest axis"),
    Setting("radius", FLOAT, 4.0, "Radius",
            "Averaged erosion radius in voxels (the size of the structuring element). "
            "0 means no erosion: the result is the voxelised, remeshed original",
            "job", min=0.0, soft_max=32.0, max=512.0, shown_for=MORPHOLOGICAL_ONLY, preset=True,
            help="averaged erosion radius in voxels (0: remesh only)"),
    Setting("iterations", INT, 1, "Iterations",
            "How many times the weathering operator is applied; more rounds the stone further",
            "job", min=1, soft_max=8, max=64, shown_for=MORPHOLOGICAL_ONLY, preset=True,
            help="how many times weathering is applied"),
    Setting("seed", INT, 0, "Seed", "Random seed; the same seed gives the same weathering", "job", min=0,
            help="random seed"),
    Setting("keep_original", BOOL, True, "Keep Original",
            "Create a new object \"<name>_weathered\" and leave the original untouched. "
            "When off, the original object's mesh is replaced (its modifiers are baked in)",
            "output", command=NOT_AN_OPTION,
            note="the file command always keeps the original: it writes only the weathered objects"),
    Setting("material_source", ENUM, "GRAINS", "Material", "Where the minerals sit inside the stone", "material",
            items=(
                Choice("GRAINS", "Grains", "Voronoi mineral grains, like sandstone or granite"),
                Choice("STRATA", "Strata", "Layers of different hardness, like limestone or slate"),
                Choice("BRICKS", "Bricks", "Bricks in running bond with softer mortar joints"),
                Choice("NOISE", "Noise", "Smooth fractal noise, like marble veining"),
                Choice("IMAGE_STACK", "Image Stack", "Slices from a folder of images stacked along Z over the object"),
            ), preset=True, aliases=("--material",), help="material source (where the minerals sit)"),
    Setting("scale", FLOAT, 0.08, "Feature Size",
            "Size of grains, thickness of strata or size of noise features, in world units",
            "material", min=1e-6, soft_max=10.0, subtype='DISTANCE', unit='LENGTH',
            shown_for=_material("GRAINS", "STRATA", "NOISE"), preset=True,
            help="grain size / strata thickness / noise feature size (world units)"),
    Setting("normal", VECTOR, (0.0, 0.0, 1.0), "Layer Normal",
            "Direction across the strata (perpendicular to the bedding planes)",
            "material", size=3, subtype='DIRECTION', shown_for=_material("STRATA"), preset=True,
            help="strata normal", metavar=("X", "Y", "Z")),
    Setting("jitter", FLOAT, 0.3, "Jitter", "How irregular the strata are, as a fraction of their thickness",
            "material", min=0.0, soft_max=1.0, max=10.0, shown_for=_material("STRATA"), preset=True,
            help="strata irregularity"),
    Setting("brick_size", VECTOR, (0.4, 0.2, 0.15), "Brick Size",
            "Length, depth and height of one brick, in world units",
            "material", size=3, min=1e-6, subtype='XYZ_LENGTH', unit='LENGTH', shown_for=_material("BRICKS"),
            preset=True, help="brick size (world units)", metavar=("L", "D", "H")),
    Setting("mortar", FLOAT, 0.03, "Mortar", "Width of the mortar joints between bricks, in world units",
            "material", min=0.0, soft_max=0.2, subtype='DISTANCE', unit='LENGTH', shown_for=_material("BRICKS"),
            preset=True, help="mortar joint width (world units)"),
    Setting("bond_offset", FLOAT, 0.5, "Bond Offset",
            "Shift of each course of bricks, as a fraction of a brick length (0.5 = running bond)",
            "material", min=0.0, max=1.0, shown_for=_material("BRICKS"), preset=True,
            help="course shift as a fraction of a brick"),
    Setting("octaves", INT, 4, "Octaves", "Layers of detail in the noise", "material", min=1, max=12,
            shown_for=_material("NOISE"), preset=True, help="noise octaves"),
    Setting("image_folder", STRING, "", "Image Folder",
            "Folder of slice images, loaded in name order and stacked along Z over the object",
            "material", subtype='DIR_PATH', shown_for=_material("IMAGE_STACK"),
            help="folder of slice images (material image_stack)"),
    Setting("permute", BOOL, False, "Permute Pixels",
            "Randomly permute each slice's pixels (the paper's way to avoid repeating slices)",
            "material", shown_for=_material("IMAGE_STACK"), preset=True,
            help="randomly permute each image slice's pixels"),
    Setting("interpolate", BOOL, False, "Interpolate Slices",
            "Blend the two nearest slices along Z instead of taking the nearest one",
            "material", shown_for=_material("IMAGE_STACK"), preset=True,
            help="blend the two nearest image slices along Z"),
    Setting("joint_sets", INT, 0, "Joint Sets",
            "Families of parallel joints (fractures) laid over the material, whose voxels take the Joint "
            "Mineral value so the stone opens into blocks along them: 1 and 2 across the bedding at right "
            "angles, 3 along it too",
            "material", min=0, max=3, preset=True, help="families of parallel joints over the material (0 to 3)"),
    Setting("joint_strike", FLOAT, 0.0, "Joint Strike",
            "Angle in degrees of the first joint set's normal from world X, about the bedding normal",
            "material", soft_min=-180.0, soft_max=180.0, shown_for=("joint_sets", (1, 2, 3)), preset=True,
            help="the first joint set's angle from world X, degrees"),
    Setting("joint_spacing", FLOAT, 0.5, "Joint Spacing", "Distance between neighbouring joints of a set, in "
            "world units", "material", min=0.0001, soft_max=10.0, subtype='DISTANCE', unit='LENGTH',
            shown_for=("joint_sets", (1, 2, 3)), preset=True, help="distance between joints of a set (world units)"),
    Setting("joint_width", FLOAT, 0.03, "Joint Width", "Width of each joint, in world units (at least a voxel)",
            "material", min=0.0001, soft_max=1.0, subtype='DISTANCE', unit='LENGTH',
            shown_for=("joint_sets", (1, 2, 3)), preset=True, help="width of each joint (world units)"),
    Setting("joint_jitter", FLOAT, 0.3, "Joint Jitter",
            "How far each joint may sit from even spacing, as a fraction of the spacing (below 1)",
            "material", min=0.0, max=0.99, subtype='FACTOR', shown_for=("joint_sets", (1, 2, 3)), preset=True,
            help="each joint's shift from even spacing, a fraction of it"),
    Setting("joint_value", FLOAT, 0.95, "Joint Mineral",
            "The material value the joints' voxels take: a value in the interval of the mineral that plays "
            "the mortar (the fragile one in the default table)",
            "material", min=0.0, max=1.0, shown_for=("joint_sets", (1, 2, 3)), preset=True,
            help="the material value of the joints' voxels (the mineral they are)"),
    Setting("anisotropy", FLOAT, 1.0, "Anisotropy",
            "How many times farther the weathering reaches along the bedding planes than across them: "
            "above 1 the soft beds cut back into ledges and grooves; 1 is the same in every direction "
            "(the paper's ball); below 1 farther across the beds. Morphological mode only",
            "material", min=0.125, max=8.0, soft_min=1.0, soft_max=4.0, preset=True,
            help="reach along the bedding over the reach across it (1: a ball)"),
    Setting("bedding_source", ENUM, "DIRECTION", "Bedding",
            "Which way the bedding planes lie for the anisotropy", "material", items=(
                Choice("DIRECTION", "Direction", "Planes with the normal Bedding Normal (world)"),
                Choice("STRATA", "Strata", "The strata material's own layers (its Layer Normal)"),
            ), preset=True, help="the bedding planes: a normal (--bedding) or the strata's own"),
    Setting("bedding", VECTOR, (0.0, 0.0, 1.0), "Bedding Normal",
            "World normal of the bedding planes; (0, 0, 1) is horizontal beds",
            "material", size=3, subtype='DIRECTION', shown_for=("bedding_source", ("DIRECTION",)), preset=True,
            metavar=("X", "Y", "Z"), help="world normal of the bedding planes ((0, 0, 1): horizontal)"),
    Setting("bedding_object", STRING, "", "Bedding Object",
            "An object whose Z axis is the bedding planes' normal (an Empty laid in the beds); overrides "
            "Bedding Normal, for the anisotropy and the joint sets",
            "material", command=BLENDER_ONLY, search="exposure_objects", shown_for=("bedding_source", ("DIRECTION",)),
            note="names a Blender object; give --bedding instead"),
    Setting("minerals", COLLECTION, (), "Minerals",
            "Mineral table: value intervals, erosion radii and colours. Empty uses the defaults",
            "minerals", preset=True, option="--mineral", metavar="NAME:LO:HI:RADIUS[:SPREAD[:R,G,B]]",
            help="a mineral row (repeat for a table); radius and spread relative to --radius"),
    Setting("auto_correlation", BOOL, True, "Auto Correlation",
            "Size the random perturbation's blobs after the material's feature size",
            "output", preset=True, help="size the perturbation's blobs after the material (--correlation-length "
                                        "turns this off)"),
    Setting("correlation_length", FLOAT, 2.0, "Correlation",
            "Size of the random perturbation's blobs in voxels; 0 varies independently per voxel",
            "output", min=0.0, soft_max=32.0, preset=True,
            help="size of the perturbation's blobs in voxels (default: follow the material; giving it turns "
                 "--auto-correlation off)"),
    Setting("smoothing", FLOAT, 1.0, "Smoothing",
            "Gaussian smoothing of the weathered surface in voxels; 0 keeps the voxel steps",
            "output", min=0.0, soft_max=4.0, max=32.0, preset=True, help="Gaussian smoothing of the result in voxels"),
    Setting("drop_fragments", FLOAT, 0.01, "Drop Fragments",
            "Remove pieces that broke off and hold less than this share of the stone they came "
            "from (0 keeps every floating piece, as the paper's operator does)",
            "output", min=0.0, max=1.0, soft_max=0.1, subtype='FACTOR', preset=True,
            help="remove broken-off pieces under this fraction of their stone (0 keeps all)"),
    Setting("target_faces", INT, 0, "Target Faces",
            "Reduce the result to about this many faces (Decimate, collapse); 0 keeps every face",
            "output", min=0, help="reduce each result to about this many faces (0 keeps all; needs Blender)"),
    Setting("mode", ENUM, "MORPHOLOGICAL", "Mode", "How the stone wears", "job",
            items=(
                Choice("MORPHOLOGICAL", "Morphological", "The paper's operator: an opening with a stochastic ball "
                                                         "per mineral, Radius and Iterations"),
                Choice("SPHEROIDAL", "Spheroidal", "Rounds convex places first (Jones et al. 2010): edges and "
                                                   "corners wear, blocks turn into boulders; Steps and Bubble Radius"),
                Choice("CAVERNOUS", "Cavernous", "Deepens what is already hollow (Jones et al. 2010): tafoni and "
                                                 "honeycombs; Steps and Bubble Radius"),
            ), preset=True, help="how the stone wears"),
    Setting("steps", INT, 30, "Steps",
            "Steps of spheroidal or cavernous weathering; each can wear at most one voxel layer",
            "job", min=0, soft_max=200, max=10000, shown_for=TAFONI_ONLY, preset=True,
            help="steps of spheroidal or cavernous weathering"),
    Setting("bubble_radius", FLOAT, 4.0, "Bubble Radius",
            "Radius in voxels of the ball that measures how convex or hollow each place is: "
            "features about its size are what rounds or deepens",
            "job", min=1.0, soft_max=16.0, max=128.0, shown_for=TAFONI_ONLY, preset=True,
            help="radius in voxels of the ball spheroidal and cavernous weathering measure with"),
    Setting("mask", STRING, "", "Mask",
            "Weather only where this vertex group or point attribute is painted (weight 1: fully, "
            "0: not at all; colours count by their brightness). Empty weathers everywhere",
            "where", command=BLENDER_ONLY, search="mask_names",
            note="names a vertex group or attribute of the Blender object"),
    Setting("invert_mask", BOOL, False, "Invert Mask", "Weather where the mask is not painted instead", "where",
            command=BLENDER_ONLY, note="inverts the mask, which is Blender data"),
    Setting("exposure_strength", FLOAT, 0.0, "Exposure",
            "How much rain and wind decide: 0 weathers every surface alike, 1 weathers each as much "
            "as it faces the weather and is not sheltered by the rest of the stone",
            "where", min=0.0, max=1.0, subtype='FACTOR', preset=True,
            help="how much rain and wind decide (0: every surface alike, 1: as exposed)"),
    Setting("exposure_direction", VECTOR, (0.0, 0.0, 1.0), "Weather From",
            "World direction the rain and wind come from; (0, 0, 1) is rain from above",
            "where", size=3, subtype='DIRECTION', preset=True, metavar=("X", "Y", "Z"),
            help="world direction the weather comes from ((0, 0, 1): from above)"),
    Setting("exposure_object", STRING, "", "Weather Object",
            "An object whose -Z axis points the way the weather goes (a Sun lamp, an Empty); "
            "overrides Weather From",
            "where", command=BLENDER_ONLY, search="exposure_objects",
            note="names a Blender object; give --exposure-direction instead"),
    Setting("runoff", FLOAT, 0.0, "Runoff",
            "How much the rain that runs down the stone decides: the rain from Weather From runs downhill, "
            "drips off overhangs, and the weathering grows with the water each place carries (1: only where "
            "water runs; sheltered undersides stay as they are)",
            "where", min=0.0, max=1.0, subtype='FACTOR', preset=True,
            help="how much the running rain decides (0: off, 1: only where water runs)"),
    Setting("wetness", BOOL, False, "Wetness",
            "Give each result vertex a \"wetness\" attribute from 0 to 1: how much of the running rain passes "
            "there, for the material to streak and darken",
            "output", help="give each result vertex a wetness attribute (0 to 1)"),
    Setting("accessibility", BOOL, False, "Accessibility",
            "Give each result vertex an \"accessibility\" attribute: the radius of the largest ball "
            "of air that touches the surface there (small in cracks and hollows), for moss and dirt",
            "output", help="give each result vertex an accessibility attribute (written to PLY; with Blender to glTF too)"),
    Setting("hollows", ENUM, "NONE", "Hollows",
            "What the StoneWeathering material does where the accessibility is small (turns "
            "Accessibility on). Needs Materials: Minerals when the source has materials of its own",
            "output", items=(
                Choice("NONE", "None", "The plain stone material"),
                Choice("DARKEN", "Darken", "Darken the places a large ball of air cannot reach (dirt, soot)"),
                Choice("MOSS", "Moss", "Grow moss in the places a large ball of air cannot reach"),
            ), help="what the material does where the accessibility is small (turns --accessibility on)"),
    Setting("materials", ENUM, "SOURCE", "Materials",
            "The result's materials. Its UV maps and point attributes always come from the source",
            "output", items=(
                Choice("SOURCE", "Source", "Keep the source's material slots, each face taking the material of the "
                                           "nearest source face (StoneWeathering when the source has no material)"),
                Choice("MINERALS", "Minerals", "The StoneWeathering material, coloured by mineral"),
            ), help="the result's materials: the source's, or the mineral-coloured StoneWeathering one "
                                  "(Blender data: the output's materials with Blender)"),
    Setting("sequence", BOOL, False, "Aging Sequence",
            "Make every iteration a separate object in a collection \"<name>_aging\", each visible "
            "only on its own frame, so scrubbing the timeline ages the stone (one weathering pass)",
            "output", help="write every iteration 1 … N, each to OUTPUT's name with _1 … _N (one weathering pass)"),
    Setting("live", BOOL, False, "Live",
            "Keep the result tied to its source and to its own settings, like a modifier: a change to either "
            "(a setting, leaving Edit Mode, sculpting, a modifier, a transform, the mask's weights) weathers it "
            "again at the Preview Resolution and swaps its mesh in place. Weather Full and a render make it at "
            "the full Resolution; turning Live off keeps the last mesh. Needs Keep Original; not with the aging "
            "sequence",
            "job", command=NOT_AN_OPTION, note="the file command weathers once; following changes is Blender's"),
    Setting("preview_resolution", INT, 64, "Preview Resolution",
            "Voxels along the longest axis while a live result follows its changes (Resolution is the full one, "
            "for Weather Full and renders)",
            "job", min=8, soft_max=256, max=2048, shown_for=("live", (True,)), command=NOT_AN_OPTION,
            note="only for live results, which need Blender"),
)

# What only the scene's settings and a result's record hold (operators.properties.STONE_WEATHERING_PG_settings).
SCENE = (
    Setting("active_mineral_index", INT, 0, "Active Mineral", "Mineral selected in the list", "hidden",
            min=0, hidden=True, command=NOT_AN_OPTION, note="which row the list shows"),
    Setting("source", STRING, "", "Weathered From",
            "Name of the object this result was made from (empty on the scene settings)", "record",
            command=NOT_AN_OPTION, note="written on each result"),
    Setting("source_mesh", STRING, "", "Source Mesh",
            "Fingerprint of the mesh this result was made from, so a bake can tell a source whose mesh a later "
            "run replaced (empty on the scene settings)", "hidden", hidden=True, command=NOT_AN_OPTION,
            note="written on each result"),
    Setting("live_source", OBJECT, None, "Live Source",
            "The object a live result follows (a pointer: it follows renames and is cleared when the source is "
            "deleted; empty on the scene settings)", "record", command=NOT_AN_OPTION,
            note="written on each live result"),
    Setting("live_key", STRING, "", "Live Key",
            "Fingerprint of the inputs (source mesh, mask, transform, settings but the resolution) the live "
            "result's mesh was made from, so undo, reopening a file or a render can tell whether it is current",
            "hidden", hidden=True, command=NOT_AN_OPTION, note="written on each live result"),
    Setting("live_resolution", INT, 0, "Live Resolution",
            "The resolution the live result's mesh was made at (0: not made live)", "hidden", min=0,
            hidden=True, command=NOT_AN_OPTION, note="written on each live result"),
)

# Settings of the file command that are no operator property.
COMMAND = (
    Setting("tile_size", INT, 0, "Tile Size",
            "Voxels along a tile's edge: the job in cubes with halos, the same result in memory bounded by the "
            "tile. 0 picks for itself: dense while the job fits in memory and the stone fills its grid, tiles "
            "beyond. Otherwise at least 8",
            "hidden", min=0, command=COMMAND_ONLY, metavar="VOXELS",
            help="voxels along a tile's edge (0: automatic, dense while the job fits in memory and the stone "
                 "fills its grid); the result is the same, only memory and time change",
            note="the operator picks its tiles itself"),
)
# The smallest tile (tile_size 0 is automatic; below this the halos outweigh the tile).
MIN_TILE = 8

# One row of the mineral table (operators.properties.STONE_WEATHERING_PG_mineral; core.settings.MineralSpec).
MINERAL = (
    Setting("name", STRING, "mineral", "Name", "Name of this mineral, shown in the list", "minerals",
            metavar="NAME",
            command=NOT_AN_OPTION, note="NAME of --mineral"),
    Setting("lower", FLOAT, 0.0, "From",
            "Lowest material value (inclusive) that belongs to this mineral; intervals must tile 0–1",
            "minerals", min=0.0, max=1.0, precision=3, metavar="LOWER",
            command=NOT_AN_OPTION, note="LOWER of --mineral"),
    Setting("upper", FLOAT, 1.0, "To",
            "Highest material value (exclusive) that belongs to this mineral; intervals must tile 0–1",
            "minerals", min=0.0, max=1.0, precision=3, metavar="UPPER",
            command=NOT_AN_OPTION, note="UPPER of --mineral"),
    Setting("radius_scale", FLOAT, 1.0, "Radius ×",
            "Erosion radius of this mineral relative to the averaged radius: "
            "above 1 erodes faster (fragile), below 1 resists (hard)",
            "minerals", min=0.0, soft_max=4.0, max=100.0, metavar="RADIUS_SCALE",
            command=NOT_AN_OPTION, note="RADIUS_SCALE of --mineral"),
    Setting("spread_scale", FLOAT, 0.33, "Spread ×",
            "Random perturbation of this mineral's radius, relative to the averaged radius",
            "minerals", min=0.0, soft_max=2.0, max=100.0, metavar="SPREAD_SCALE",
            command=NOT_AN_OPTION, note="SPREAD_SCALE of --mineral"),
    Setting("colour", VECTOR, (0.5, 0.5, 0.5), "Colour", "Colour of this mineral in the result's colour attribute",
            "minerals", size=3, min=0.0, max=1.0, subtype='COLOR', metavar="R,G,B",
            command=NOT_AN_OPTION, note="R,G,B of --mineral"),
)

# The mineral table a fresh scene shows and an empty table stands for, as MINERAL's fields.
DEFAULT_MINERALS = (
    {"name": "hard", "lower": 0.0, "upper": 0.45, "radius_scale": 0.9, "spread_scale": 0.33,
     "colour": (0.55, 0.52, 0.47)},
    {"name": "medium", "lower": 0.45, "upper": 0.8, "radius_scale": 1.0, "spread_scale": 0.33,
     "colour": (0.45, 0.40, 0.34)},
    {"name": "fragile", "lower": 0.8, "upper": 1.0, "radius_scale": 1.5, "spread_scale": 0.33,
     "colour": (0.30, 0.27, 0.23)},
)

# The bake operator's properties (object.weather_stone_bake, operators/bake.py): maps of a result baked onto
# a copy of its source. The file command's --bake SIZE is `size`; the rest it leaves at their defaults.
BAKE = (
    Setting("size", INT, 2048, "Size", "Width and height of each map in pixels (8 to 16384)", "bake", min=8,
            soft_max=8192, max=16384, refused_not_clamped=True, command=NOT_AN_OPTION,
            note="the file command's --bake SIZE"),
    Setting("directory", STRING, "//textures/", "Folder",
            "Where the maps are written, named after the baked object: <name>_normal.png, _occlusion.png, "
            "_colour.png and _depth.png; // is the .blend's folder (the current working directory for a file "
            "never saved)",
            "bake", subtype='DIR_PATH', command=NOT_AN_OPTION,
            note="the file command writes them beside OUTPUT, in <name>_maps/"),
    Setting("samples", INT, 16, "Samples", "Cycles samples per texel (the occlusion map's noise)", "bake",
            min=1, soft_max=256, command=NOT_AN_OPTION, note="the file command uses the default"),
    Setting("margin", INT, 16, "Margin", "Pixels each UV island's colours spread beyond it, so "
                                         "filtering at seams does not pick up the background",
            "bake", min=0, soft_max=64, command=NOT_AN_OPTION, note="the file command uses the default"),
    Setting("smart_uv", BOOL, False, "Smart UV Project",
            "Unwrap the baked copy with Smart UV Project when the source has no UV map (the source keeps none)",
            "bake", command=NOT_AN_OPTION, note="the file command uses the default"),
)

# The add-on's preferences (operators.preferences): this machine's, not a job's.
PREFERENCES = (
    Setting("memory_limit", FLOAT, 0.0, "Memory Limit (MiB)",
            "Refuse jobs whose estimated peak memory exceeds this (or the memory available now, "
            "if less); 0 uses the memory available now",
            "preferences", min=0.0, command=NOT_AN_OPTION,
            note="the file command reads STONE_WEATHERING_MEMORY_LIMIT"),
    Setting("cluster_address", STRING, "", "Cluster Address",
            "A Dask scheduler (tcp://host:8786) whose workers weather the tiles of a job too big for "
            "this machine; needs the distributed package in Blender's Python. Empty: tiles run here",
            "preferences", command=NOT_AN_OPTION, note="without Blender: --scheduler"),
)

_BY_NAME = {s.name: s for s in (*WEATHER, *SCENE, *COMMAND)}
_MINERAL_BY_NAME = {s.name: s for s in MINERAL}
_BAKE_BY_NAME = {s.name: s for s in BAKE}

# The operator's property names, in order; the mineral table's fields.
WEATHER_NAMES = tuple(s.name for s in WEATHER)
MINERAL_FIELDS = tuple(s.name for s in MINERAL)


def setting(name: str) -> Setting:
    """The operator, scene or command setting called `name`."""
    return _BY_NAME[name]


def mineral_field(name: str) -> Setting:
    """The mineral table's field called `name`."""
    return _MINERAL_BY_NAME[name]


def bake_setting(name: str) -> Setting:
    """The bake operator's property called `name`."""
    return _BAKE_BY_NAME[name]


def default(name: str):
    """The default of setting `name`."""
    return _BY_NAME[name].default


def preset_names() -> tuple:
    """The settings a preset sets besides the mineral table, in the order it writes them."""
    return tuple(s.name for s in WEATHER if s.preset and s.type != COLLECTION)


def showing(name: str, value) -> tuple:
    """The names of the settings shown only when setting `name` is `value` (e.g. the material's fields)."""
    return tuple(s.name for s in WEATHER if s.shown_for is not None and s.shown_for[0] == name
                 and value in s.shown_for[1])
