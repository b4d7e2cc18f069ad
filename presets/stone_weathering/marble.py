import bpy
settings = bpy.context.scene.stone_weathering

settings.radius = 4.0
settings.iterations = 2
settings.material_source = 'NOISE'
settings.scale = 0.3
settings.normal = (0.0, 0.0, 1.0)
settings.jitter = 0.3
settings.brick_size = (0.4, 0.2, 0.15)
settings.mortar = 0.03
settings.bond_offset = 0.5
settings.octaves = 5
settings.permute = False
settings.interpolate = False
settings.auto_correlation = True
settings.correlation_length = 2.0
settings.smoothing = 1.5
settings.drop_fragments = 0.01
settings.mode = 'MORPHOLOGICAL'
settings.steps = 30
settings.bubble_radius = 4.0
settings.exposure_strength = 0.0
settings.exposure_direction = (0.0, 0.0, 1.0)

settings.minerals.clear()
mineral = settings.minerals.add()
mineral.name = 'calcite'
mineral.lower = 0.0
mineral.upper = 0.6
mineral.radius_scale = 0.9
mineral.spread_scale = 0.25
mineral.colour = (0.88, 0.87, 0.84)
mineral = settings.minerals.add()
mineral.name = 'grey vein'
mineral.lower = 0.6
mineral.upper = 0.85
mineral.radius_scale = 1.2
mineral.spread_scale = 0.3
mineral.colour = (0.55, 0.56, 0.58)
mineral = settings.minerals.add()
mineral.name = 'dark vein'
mineral.lower = 0.85
mineral.upper = 1.0
mineral.radius_scale = 1.6
mineral.spread_scale = 0.35
mineral.colour = (0.22, 0.23, 0.25)
settings.active_mineral_index = 0
