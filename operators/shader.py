"""The shader of weathered results: the "StoneWeathering" material and its nodes."""
from __future__ import annotations

import bpy

from . import mesh_io

MATERIAL_NAME = "StoneWeathering"


def result_material(depth_scale: float) -> bpy.types.Material:
    """The shared "StoneWeathering" material: mineral colours, darkened in weathered hollows.

    Reused when it exists so an artist who rewired it keeps their shader for every later result.
    """
    material = bpy.data.materials.get(MATERIAL_NAME)
    if material is not None and material.library is None and material.node_tree is not None:
        return material
    material = bpy.data.materials.new(MATERIAL_NAME)
    if bpy.app.version < (5, 0, 0):  # always on, and deprecated, from 5.0
        material.use_nodes = True
    nodes = material.node_tree.nodes
    links = material.node_tree.links
    nodes.clear()

    output = nodes.new("ShaderNodeOutputMaterial")
    output.location = (600, 0)
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (300, 0)
    bsdf.inputs["Roughness"].default_value = 0.85
    links.new(bsdf.outputs["BSDF"], output.inputs["Surface"])

    colour = nodes.new("ShaderNodeAttribute")
    colour.name = colour.label = "Mineral colour"
    colour.attribute_type = 'GEOMETRY'
    colour.attribute_name = mesh_io.COLOUR_ATTRIBUTE
    colour.location = (-500, 150)

    depth = nodes.new("ShaderNodeAttribute")
    depth.name = depth.label = "Weathering depth (world units)"
    depth.attribute_type = 'GEOMETRY'
    depth.attribute_name = mesh_io.DEPTH_ATTRIBUTE
    depth.location = (-500, -150)

    darken = nodes.new("ShaderNodeMapRange")
    darken.name = darken.label = "Darken hollows (depth → brightness)"
    darken.location = (-250, -150)
    darken.clamp = True
    darken.inputs["From Min"].default_value = 0.0
    darken.inputs["From Max"].default_value = max(depth_scale, 1e-6)
    darken.inputs["To Min"].default_value = 1.0
    darken.inputs["To Max"].default_value = 0.6
    links.new(depth.outputs["Fac"], darken.inputs["Value"])

    shade = nodes.new("ShaderNodeHueSaturation")
    shade.name = shade.label = "Weathered colour"
    shade.location = (0, 100)
    links.new(colour.outputs["Color"], shade.inputs["Color"])
    links.new(darken.outputs["Result"], shade.inputs["Value"])
    links.new(shade.outputs["Color"], bsdf.inputs["Base Color"])

    material.diffuse_color = (0.45, 0.41, 0.36, 1.0)
    material.roughness = 0.85
    return material
