import bpy
settings = bpy.context.scene.stone_weathering

settings.radius = 5.0
settings.iterations = 2
settings.material_source = 'STRATA'
settings.scale = 0.08
settings.normal = (0.0, 0.0, 1.0)
settings.jitter = 0.45
settings.brick_size = (0.4, 0.2, 0.15)
settings.mortar = 0.03
settings.bond_offset = 0.5
settings.octaves = 4
settings.permute = False
settings.interpolate = False
settings.auto_correlation = True
settings.correlation_length = 2.0
settings.smoothing = 1.2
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
mineral.upper = 0.35
mineral.radius_scale = 0.9
mineral.spread_scale = 0.3
mineral.colour = (0.76, 0.62, 0.42)
mineral = settings.minerals.add()
mineral.name = 'cemented sand'
mineral.lower = 0.35
mineral.upper = 0.75
mineral.radius_scale = 1.0
mineral.spread_scale = 0.4
mineral.colour = (0.7, 0.52, 0.33)
mineral = settings.minerals.add()
mineral.name = 'clay band'
mineral.lower = 0.75
mineral.upper = 1.0
mineral.radius_scale = 1.8
mineral.spread_scale = 0.5
mineral.colour = (0.58, 0.38, 0.22)
settings.active_mineral_index = 0
