"""Where new objects go in the scene: beside their source, in its collection."""


def beside(context, source):
    """The collection `source` is linked to in this scene (the first local one), or the scene's own
    collection when it is in none (or only in a library's): where what is made from it goes."""
    in_scene = set(context.scene.collection.children_recursive)
    return next((c for c in source.users_collection if c.library is None and c in in_scene),
                context.scene.collection)
