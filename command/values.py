"""The file command's values: core.schema's defaults and hard ranges as Blender stores them, a complete set
resolved from the defaults, a preset and the options, and its translation into core's ``WeatherSettings``.

Values are operator property names. Blender stores float properties in single precision, so defaults and
preset values are rounded to it here as Blender rounds them; values given on the command line are passed
as given, as the operator receives them. ``settings_from_holder`` is the one translation of the operator's
properties into settings: ``operators.properties.weather_settings`` is it too.
"""
from __future__ import annotations

import dataclasses
import struct
from types import SimpleNamespace

from .engine import DEFAULT_MINERALS, MaterialSource, MineralSpec, WeatherSettings, schema, standard_joints


def single(value):
    """`value` as Blender stores a float property: single precision (tuples element by element)."""
    if isinstance(value, (tuple, list)):
        return tuple(single(v) for v in value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return value
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


# Blender's limits for properties declared without min or max.
FLT_MAX = single(3.4028234663852886e38)
INT_MAX = 2**31 - 1
INT_MIN = -(2**31)

NUMERIC = (schema.INT, schema.FLOAT, schema.VECTOR)


def stored(setting: schema.Setting, value):
    """A value of `setting` as its Blender property holds it (floats in single precision)."""
    return single(value) if setting.type in (schema.FLOAT, schema.VECTOR) else value


def hard_range(setting: schema.Setting) -> tuple:
    """(hard minimum, hard maximum) of a numeric setting, as Blender reports them (single precision)."""
    whole = setting.type == schema.INT
    low = setting.min if setting.min is not None else (INT_MIN if whole else -FLT_MAX)
    high = setting.max if setting.max is not None else (INT_MAX if whole else FLT_MAX)
    return (low, high) if whole else (single(low), single(high))


def _mineral_row(row: dict) -> dict:
    return {f.name: stored(f, row[f.name]) for f in schema.MINERAL}


# Every operator property's default, in its order; a fresh scene's mineral table holds the schema's
# DEFAULT_MINERALS (operators.properties.fill_minerals).
DEFAULTS = {s.name: tuple(_mineral_row(r) for r in schema.DEFAULT_MINERALS) if s.type == schema.COLLECTION
            else stored(s, s.default) for s in schema.WEATHER}
# Settings that name Blender data (a vertex group, an object): the trimesh path refuses them.
BLENDER_ONLY = tuple(s.name for s in schema.WEATHER if s.command == schema.BLENDER_ONLY)
# Settings of the command that are no operator property: how a job is split, not what it makes (tiles give
# the dense result), so the Blender path leaves them to the operator.
COMMAND_ONLY = {s.name: s.default for s in schema.COMMAND}
MINERAL_DEFAULTS = {f.name: stored(f, f.default) for f in schema.MINERAL}
ENUMS = {s.name: s.ids for s in schema.WEATHER if s.type == schema.ENUM}
MATERIALS = tuple(kind.lower() for kind in ENUMS["material_source"])
RANGES = {s.name: hard_range(s) for s in (*schema.WEATHER, *schema.COMMAND) if s.type in NUMERIC}
MINERAL_RANGES = {f.name: hard_range(f) for f in schema.MINERAL if f.type in NUMERIC}


def resolve(props: dict | None = None, preset: dict | None = None) -> dict:
    """Every setting: the defaults, the preset's on top, the command line's (`props`) on top of those."""
    values = dict(DEFAULTS)
    values.update(preset or {})
    values.update(props or {})
    values["minerals"] = tuple(dict(row) for row in values["minerals"])
    return values


def holder(values: dict) -> SimpleNamespace:
    """`values` with attribute access, like ``operators.properties.settings_holder`` gives the operator."""
    plain = dict(values)
    plain["minerals"] = [SimpleNamespace(**row) for row in values["minerals"]]
    return SimpleNamespace(**plain)


def weather_settings(values: dict, images=None) -> WeatherSettings:
    """The core settings a complete set of values describes (the command line's, with its tile size)."""
    settings = settings_from_holder(holder(values), images)
    if "tile_size" in values:
        settings = dataclasses.replace(settings, tile_size=int(values["tile_size"]))
    return settings


def settings_from_holder(props, images=None) -> WeatherSettings:
    """The core settings any holder of the operator's settings describes (attribute access: the operator,
    the scene's or a result's record, :func:`holder`); the one translation both the file command and
    ``operators.properties.weather_settings`` use.

    The mask (a vertex group or attribute) and a weather object are Blender data: the Blender path reads
    them (operators.inputs), the trimesh path refuses them (scripts/weather_file.py).
    """
    material = MaterialSource(
        kind=props.material_source.lower(),
        scale=float(props.scale),
        normal=tuple(float(v) for v in props.normal),
        jitter=float(props.jitter),
        brick_size=tuple(float(v) for v in props.brick_size),
        mortar=float(props.mortar),
        bond_offset=float(props.bond_offset),
        octaves=int(props.octaves),
        images=images,
        permute=bool(props.permute),
        interpolate=bool(props.interpolate),
        joints=standard_joints(int(props.joint_sets), strike=float(props.joint_strike),
                               spacing=float(props.joint_spacing), width=float(props.joint_width),
                               jitter=float(props.joint_jitter),
                               bedding=tuple(float(v) for v in (props.normal if props.bedding_source == 'STRATA'
                                                                else props.bedding))),
        joint_value=float(props.joint_value),
    )
    minerals = tuple(
        MineralSpec(m.name, float(m.lower), float(m.upper), float(m.radius_scale),
                    float(m.spread_scale), tuple(float(c) for c in m.colour))
        for m in props.minerals) or DEFAULT_MINERALS
    return WeatherSettings(
        resolution=int(props.resolution),
        radius=float(props.radius),
        iterations=int(props.iterations),
        seed=int(props.seed),
        minerals=minerals,
        material=material,
        correlation_length=None if props.auto_correlation else float(props.correlation_length),
        smoothing=float(props.smoothing),
        drop_fragments=float(props.drop_fragments),
        keep_steps=bool(props.sequence),
        mode=props.mode.lower(),
        steps=int(props.steps),
        bubble_radius=float(props.bubble_radius),
        exposure_direction=tuple(float(v) for v in props.exposure_direction),
        exposure_strength=float(props.exposure_strength),
        invert_mask=bool(props.invert_mask),
        anisotropy=float(props.anisotropy),
        bedding=tuple(float(v) for v in props.bedding),
        bedding_source=props.bedding_source.lower(),
        runoff=float(props.runoff),
        wetness=bool(props.wetness),
        # The material's hollows read the attribute: asking for them asks for it.
        accessibility=bool(props.accessibility) or props.hollows != 'NONE',
    )
