"""Shader-node helpers the operators' materials share: a node tree in use on every Blender line, and sockets
found by identifier."""
import bpy


def node_tree(owner):
    """The node tree of `owner` (a material or a world), switched on first where Blender still asks for it:
    from 5.0 it is always on and ``use_nodes`` is deprecated."""
    if bpy.app.version < (5, 0, 0):
        owner.use_nodes = True
    return owner.node_tree


def socket(sockets, identifier: str):
    """The socket of `sockets` (a node's inputs or outputs) with that identifier: names changed across
    versions (Fac → Factor in 5.x) and the Mix node has several inputs called "A" (one per data type)."""
    return next(s for s in sockets if s.identifier == identifier)


def input_socket(node, identifier: str):
    """`node`'s input with that identifier."""
    return socket(node.inputs, identifier)


def output_socket(node, identifier: str):
    """`node`'s output with that identifier."""
    return socket(node.outputs, identifier)
