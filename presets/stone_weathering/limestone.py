import bpy
settings = bpy.context.scene.stone_weathering

settings.radius = 6.0
settings.iterations = 3
settings.material_source = 'STRATA'
settings.scale = 0.12
settings.normal = (0.0, 0.0, 1.0)
settings.jitter = 0.25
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
settings.exposure_strength = 0.0
settings.exposure_direction = (0.0, 0.0, 1.0)

settings.minerals.clear()
mineral = settings.minerals.add()
mineral.name = 'micrite'
mineral.lower = 0.0
mineral.upper = 0.5
mineral.radius_scale = 0.8
mineral.spread_scale = 0.33
mineral.colour = (0.8, 0.77, 0.68)
mineral = settings.minerals.add()
mineral.name = 'shelly bed'
mineral.lower = 0.5
mineral.upper = 0.85
mineral.radius_scale = 1.1
mineral.spread_scale = 0.4
mineral.colour = (0.72, 0.68, 0.58)
mineral = settings.minerals.add()
mineral.name = 'marl parting'
mineral.lower = 0.85
mineral.upper = 1.0
mineral.radius_scale = 2.0
mineral.spread_scale = 0.5
mineral.colour = (0.55, 0.52, 0.45)
settings.active_mineral_index = 0
