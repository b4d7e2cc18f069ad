import bpy
settings = bpy.context.scene.stone_weathering

settings.radius = 5.0
settings.iterations = 3
settings.material_source = 'STRATA'
settings.scale = 0.1
settings.normal = (0.0, 0.0, 1.0)
settings.jitter = 0.35
settings.brick_size = (0.4, 0.2, 0.15)
settings.mortar = 0.03
settings.bond_offset = 0.5
settings.octaves = 4
settings.permute = False
settings.interpolate = False
settings.auto_correlation = True
settings.correlation_length = 2.0
settings.smoothing = 1.0
settings.drop_fragments = 0.01
settings.mode = 'MORPHOLOGICAL'
settings.steps = 30
settings.bubble_radius = 4.0
settings.exposure_strength = 0.9
settings.exposure_direction = (-0.96, 0.0, 0.28)

settings.minerals.clear()
mineral = settings.minerals.add()
mineral.name = 'sandstone'
mineral.lower = 0.0
mineral.upper = 0.5
mineral.radius_scale = 0.8
mineral.spread_scale = 0.3
mineral.colour = (0.62, 0.55, 0.45)
mineral = settings.minerals.add()
mineral.name = 'siltstone'
mineral.lower = 0.5
mineral.upper = 0.8
mineral.radius_scale = 1.2
mineral.spread_scale = 0.4
mineral.colour = (0.48, 0.44, 0.38)
mineral = settings.minerals.add()
mineral.name = 'shale'
mineral.lower = 0.8
mineral.upper = 1.0
mineral.radius_scale = 2.2
mineral.spread_scale = 0.5
mineral.colour = (0.3, 0.29, 0.28)
settings.active_mineral_index = 0
