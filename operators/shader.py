"""The shader of weathered results: the "StoneWeathering" material and its nodes.

One builder, :func:`build_stone_nodes`, makes the stone shader for the operator's results and for the
main job's renders (scripts/render.py), so what an artist gets with one click is what the pictures show.
"""
from __future__ import annotations

import bpy

from . import mesh_io
from .nodes import input_socket, node_tree, output_socket

MATERIAL_NAME = "StoneWeathering"
# The nodes an artist rewires to use the attributes differently (their names are also their labels).
COLOUR_NODE = "Mineral colour"
DEPTH_NODE = "Weathering depth (world units)"
ACCESSIBILITY_NODE = "Accessibility (world units)"
WETNESS_NODE = "Wetness (0 to 1)"
# Where the most water runs the stone is this much darker (the multiply colour) and this much less rough.
WET_COLOUR = (0.55, 0.52, 0.5)
WET_GLOSS = 0.35
# Hollows where no ball of air wider than this many voxels reaches get the full moss or darkening.
HOLLOW_VOXELS = 3.0
MOSS_COLOUR = (0.10, 0.16, 0.04)
HOLLOW_MATERIALS = {'NONE': MATERIAL_NAME, 'DARKEN': MATERIAL_NAME + " Dark Hollows",
                    'MOSS': MATERIAL_NAME + " Moss"}
FALLBACK_COLOUR = (0.45, 0.41, 0.36)


def result_material(depth_scale: float, feature_size: float | None = None, hollows: str = 'NONE') -> bpy.types.Material:
    """The shared "StoneWeathering" material: mineral colours with crystal speckle and mottling, dirt in
    the weathered hollows and a faint bump. hollows 'DARKEN' or 'MOSS' gives its variant (its own name)
    that darkens, or grows moss in, the places of small ``accessibility``.

    depth_scale: the weathering depth (world units) at which hollows are darkest, about the erosion radius.
    feature_size: world size of one crystal; by default a quarter of depth_scale (a voxel at the default
    radius), so the speckle stays finer than the relief the weathering carved.
    Reused when it exists so an artist who rewired it keeps their shader for every later result.
    """
    name = HOLLOW_MATERIALS[hollows]
    material = bpy.data.materials.get(name)
    if material is not None and material.library is None and material.node_tree is not None:
        return material
    material = bpy.data.materials.new(name)
    voxel = depth_scale / 4.0 if feature_size is None else feature_size
    build_stone_nodes(material, depth_scale=depth_scale, feature_size=voxel,
                      hollows=hollows, hollow_size=HOLLOW_VOXELS * voxel)
    return material


def _node(nodes, kind, location, label="", **inputs):
    node = nodes.new(kind)
    node.location = location
    if label:
        node.name = node.label = label
    for identifier, value in inputs.items():
        input_socket(node, identifier).default_value = value
    return node


def _map_range(nodes, location, label, source, target):
    node = _node(nodes, "ShaderNodeMapRange", location, label)
    node.clamp = True
    for name, value in zip(("From Min", "From Max", "To Min", "To Max"), (*source, *target)):
        input_socket(node, name).default_value = value
    return node


def _math(nodes, location, label, operation):
    node = _node(nodes, "ShaderNodeMath", location, label)
    node.operation = operation
    return node


def _mix_colour(nodes, location, label, blend="MIX"):
    node = _node(nodes, "ShaderNodeMix", location, label)
    node.data_type = 'RGBA'
    node.blend_type = blend
    return node


def build_stone_nodes(material, *, feature_size: float, depth_scale: float,
                      fallback_colour=FALLBACK_COLOUR, roughness: float = 0.85, hollows: str = 'NONE',
                      hollow_size: float = 0.0) -> None:
    """Replace `material`'s nodes with the stone shader: a rough Principled BSDF whose colour is the
    ``mineral_colour`` attribute times a per-crystal speckle and a softer mottling (so mineral zones read
    as granular stone, not flat paint), darkened by ``weathering_depth`` (dirt in the pits), darker and
    glossier with the ``wetness`` attribute where it is there (streaks where the rain runs), with a faint
    bump from the crystals (the geometry carries the real relief).

    Objects without the colour attribute get `fallback_colour`: Cycles gives black for a missing one.
    hollows 'DARKEN' or 'MOSS': where the ``accessibility`` attribute is below `hollow_size` (world units:
    only a ball smaller than that touches the surface there) the colour darkens or turns to moss, fully at
    0; vertices without a value (0 where nothing was measured, or no attribute) are left alone.
    """
    tree = node_tree(material)
    nodes, links = tree.nodes, tree.links
    nodes.clear()
    link = links.new
    crystal = 1.0 / max(feature_size, 1e-6)

    output = _node(nodes, "ShaderNodeOutputMaterial", (900, 0))
    bsdf = _node(nodes, "ShaderNodeBsdfPrincipled", (600, 0), Roughness=roughness)
    input_socket(bsdf, "Specular IOR Level").default_value = 0.25  # dull stone, not wet
    link(output_socket(bsdf, "BSDF"), input_socket(output, "Surface"))

    colour = _node(nodes, "ShaderNodeAttribute", (-600, 250), COLOUR_NODE)
    colour.attribute_type = 'GEOMETRY'
    colour.attribute_name = mesh_io.COLOUR_ATTRIBUTE
    depth = _node(nodes, "ShaderNodeAttribute", (-600, -100), DEPTH_NODE)
    depth.attribute_type = 'GEOMETRY'
    depth.attribute_name = mesh_io.DEPTH_ATTRIBUTE

    has_colour = _math(nodes, (-380, 400), "Has the colour attribute", 'GREATER_THAN')
    input_socket(has_colour, "Value_001").default_value = 0.0
    link(output_socket(colour, "Fac"), input_socket(has_colour, "Value"))
    base = _mix_colour(nodes, (-180, 300), "Mineral colour or fallback")
    input_socket(base, "A_Color").default_value = (*fallback_colour, 1.0)
    link(output_socket(has_colour, "Value"), input_socket(base, "Factor_Float"))
    link(output_socket(colour, "Color"), input_socket(base, "B_Color"))

    # A random brightness per crystal (a Voronoi cell about feature_size across), times a mottling a few
    # crystals across.
    coords = _node(nodes, "ShaderNodeTexCoord", (-1200, -450))
    crystals = _node(nodes, "ShaderNodeTexVoronoi", (-980, -600), "Crystals", Scale=crystal)
    link(output_socket(coords, "Object"), input_socket(crystals, "Vector"))
    crystal_value = _node(nodes, "ShaderNodeSeparateColor", (-780, -650))
    link(output_socket(crystals, "Color"), input_socket(crystal_value, "Color"))
    speckle = _map_range(nodes, (-580, -600), "Crystal speckle", (0.0, 1.0), (0.7, 1.2))
    link(output_socket(crystal_value, "Red"), input_socket(speckle, "Value"))
    noise = _node(nodes, "ShaderNodeTexNoise", (-980, -300), "Mottling noise", Scale=0.25 * crystal,
                  Detail=4.0, Roughness=0.6)
    link(output_socket(coords, "Object"), input_socket(noise, "Vector"))
    mottle = _map_range(nodes, (-580, -350), "Mottling", (0.3, 0.7), (0.85, 1.1))
    link(output_socket(noise, "Fac"), input_socket(mottle, "Value"))
    grain = _math(nodes, (-380, -450), "Grain", 'MULTIPLY')
    link(output_socket(speckle, "Result"), input_socket(grain, "Value"))
    link(output_socket(mottle, "Result"), input_socket(grain, "Value_001"))

    dirt = _map_range(nodes, (-380, -150), "Dirt in hollows (depth → brightness)",
                      (0.0, max(depth_scale, 1e-6)), (1.0, 0.72))
    link(output_socket(depth, "Fac"), input_socket(dirt, "Value"))
    shade = _math(nodes, (-180, -300), "Grain × dirt", 'MULTIPLY')
    link(output_socket(grain, "Value"), input_socket(shade, "Value"))
    link(output_socket(dirt, "Result"), input_socket(shade, "Value_001"))
    grey = _node(nodes, "ShaderNodeCombineColor", (0, -300))
    for channel in ("Red", "Green", "Blue"):
        link(output_socket(shade, "Value"), input_socket(grey, channel))
    stone = _mix_colour(nodes, (200, 150), "Weathered colour", blend='MULTIPLY')
    input_socket(stone, "Factor_Float").default_value = 1.0
    link(output_socket(base, "Result_Color"), input_socket(stone, "A_Color"))
    link(output_socket(grey, "Color"), input_socket(stone, "B_Color"))
    surface = output_socket(stone, "Result_Color")
    surface = _wet(nodes, link, surface, bsdf, roughness)
    if hollows != 'NONE':
        surface = _hollows(nodes, link, surface, hollows, hollow_size)
    link(surface, input_socket(bsdf, "Base Color"))

    bump = _node(nodes, "ShaderNodeBump", (380, -350), "Crystal bump", Strength=0.3,
                 Distance=0.5 * feature_size)
    link(output_socket(crystals, "Distance"), input_socket(bump, "Height"))
    link(output_socket(bump, "Normal"), input_socket(bsdf, "Normal"))

    material.diffuse_color = (*fallback_colour, 1.0)  # the viewport's solid mode
    material.roughness = roughness


def _wet(nodes, link, colour, bsdf, roughness: float):
    """`colour` darkened, and the stone made glossier, in proportion to the ``wetness`` attribute (issue 24:
    streaks where the rain runs). A mesh without the attribute reads 0 there: nothing changes."""
    wet = _node(nodes, "ShaderNodeAttribute", (-600, -1200), WETNESS_NODE)
    wet.attribute_type = 'GEOMETRY'
    wet.attribute_name = mesh_io.WETNESS_ATTRIBUTE
    mix = _mix_colour(nodes, (300, -150), "Wet streaks", blend='MULTIPLY')
    link(output_socket(wet, "Fac"), input_socket(mix, "Factor_Float"))
    link(colour, input_socket(mix, "A_Color"))
    input_socket(mix, "B_Color").default_value = (*WET_COLOUR, 1.0)
    gloss = _map_range(nodes, (300, -450), "Wet gloss (wetness → roughness)", (0.0, 1.0),
                       (roughness, max(0.0, roughness - WET_GLOSS)))
    link(output_socket(wet, "Fac"), input_socket(gloss, "Value"))
    link(output_socket(gloss, "Result"), input_socket(bsdf, "Roughness"))
    return output_socket(mix, "Result_Color")


def _hollows(nodes, link, colour, hollows: str, size: float):
    """`colour` darkened, or mossed, where the accessibility attribute is small (see build_stone_nodes)."""
    reach = _node(nodes, "ShaderNodeAttribute", (-600, -800), ACCESSIBILITY_NODE)
    reach.attribute_type = 'GEOMETRY'
    reach.attribute_name = mesh_io.ACCESSIBILITY_ATTRIBUTE
    enclosed = _map_range(nodes, (-380, -800), "Enclosed (accessibility → 1 in hollows)",
                          (0.0, max(size, 1e-6)), (1.0, 0.0))
    link(output_socket(reach, "Fac"), input_socket(enclosed, "Value"))
    measured = _math(nodes, (-380, -1000), "Measured", 'GREATER_THAN')
    input_socket(measured, "Value_001").default_value = 0.0
    link(output_socket(reach, "Fac"), input_socket(measured, "Value"))
    amount = _math(nodes, (-180, -900), "Hollow amount", 'MULTIPLY')
    link(output_socket(enclosed, "Result"), input_socket(amount, "Value"))
    link(output_socket(measured, "Value"), input_socket(amount, "Value_001"))
    mix = _mix_colour(nodes, (400, -100), "Moss in hollows" if hollows == 'MOSS' else "Dark hollows",
                      blend='MIX' if hollows == 'MOSS' else 'MULTIPLY')
    link(output_socket(amount, "Value"), input_socket(mix, "Factor_Float"))
    link(colour, input_socket(mix, "A_Color"))
    input_socket(mix, "B_Color").default_value = (*MOSS_COLOUR, 1.0) if hollows == 'MOSS' else (0.35, 0.33, 0.3, 1.0)
    return output_socket(mix, "Result_Color")
