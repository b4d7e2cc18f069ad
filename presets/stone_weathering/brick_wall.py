import bpy
settings = bpy.context.scene.stone_weathering

settings.radius = 3.0
settings.iterations = 2
settings.material_source = 'BRICKS'
settings.scale = 0.08
settings.normal = (0.0, 0.0, 1.0)
settings.jitter = 0.3
settings.brick_size = (0.22, 0.105, 0.065)
settings.mortar = 0.01
settings.bond_offset = 0.5
settings.octaves = 4
settings.permute = False
settings.interpolate = False
settings.auto_correlation = True
settings.correlation_length = 2.0
settings.smoothing = 0.8
settings.drop_fragments = 0.01
settings.mode = 'MORPHOLOGICAL'
settings.steps = 30
settings.bubble_radius = 4.0
settings.exposure_strength = 0.0
settings.exposure_direction = (0.0, 0.0, 1.0)

settings.minerals.clear()
mineral = settings.minerals.add()
mineral.name = 'mortar'
mineral.lower = 0.0
mineral.upper = 0.2
mineral.radius_scale = 2.5
mineral.spread_scale = 0.5
mineral.colour = (0.62, 0.6, 0.55)
mineral = settings.minerals.add()
mineral.name = 'hard brick'
mineral.lower = 0.2
mineral.upper = 0.7
mineral.radius_scale = 0.9
mineral.spread_scale = 0.25
mineral.colour = (0.45, 0.16, 0.1)
mineral = settings.minerals.add()
mineral.name = 'soft brick'
mineral.lower = 0.7
mineral.upper = 1.0
mineral.radius_scale = 1.3
mineral.spread_scale = 0.4
mineral.colour = (0.55, 0.24, 0.14)
settings.active_mineral_index = 0
