import bpy
settings = bpy.context.scene.stone_weathering

settings.radius = 3.0
settings.iterations = 1
settings.material_source = 'GRAINS'
settings.scale = 0.08
settings.normal = (0.0, 0.0, 1.0)
settings.jitter = 0.3
settings.brick_size = (0.4, 0.2, 0.15)
settings.mortar = 0.03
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
mineral.name = 'quartz'
mineral.lower = 0.0
mineral.upper = 0.4
mineral.radius_scale = 1.0
mineral.spread_scale = 0.2
mineral.colour = (0.8, 0.78, 0.75)
mineral = settings.minerals.add()
mineral.name = 'feldspar'
mineral.lower = 0.4
mineral.upper = 0.8
mineral.radius_scale = 1.15
mineral.spread_scale = 0.33
mineral.colour = (0.72, 0.55, 0.5)
mineral = settings.minerals.add()
mineral.name = 'mica'
mineral.lower = 0.8
mineral.upper = 1.0
mineral.radius_scale = 1.7
mineral.spread_scale = 0.4
mineral.colour = (0.08, 0.08, 0.09)
settings.active_mineral_index = 0
