"""What the artist sees: sidebar panel, Object menu, tooltips, presets, the mineral list, registration."""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import bpy
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]

SHIPPED = {
    "sandstone": 'STRATA',
    "granite": 'GRAINS',
    "marble": 'NOISE',
    "limestone": 'STRATA',
    "brick_wall": 'BRICKS',
    "sea_cliff": 'STRATA',
    "desert_tafoni": 'GRAINS',
    "bedded_sandstone_cliff": 'STRATA',
    "limestone_under_runoff": 'NOISE',
}


def test_panel_lives_in_the_weathering_sidebar_tab():
    panel = bpy.types.VIEW3D_PT_stone_weathering
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ('VIEW_3D', 'UI', "Weathering")


def test_object_menu_offers_the_operator(ext):
    draw_functions = bpy.types.VIEW3D_MT_object._dyn_ui_initialize()
    assert ext.ui.menus.draw_object_menu in draw_functions


def rna_properties(rna):
    return [p for p in rna.properties if p.identifier not in {"rna_type", "bl_idname"}]


def test_every_property_has_a_tooltip(ext):
    properties = ext.operators.properties
    structs = [
        properties.STONE_WEATHERING_PG_settings.bl_rna,
        properties.STONE_WEATHERING_PG_mineral.bl_rna,
        ext.operators.preferences.STONE_WEATHERING_preferences.bl_rna,
        bpy.ops.object.weather_stone.get_rna_type(),
    ]
    missing = [f"{s.identifier}.{p.identifier}" for s in structs for p in rna_properties(s)
               if not p.description.strip()]
    assert missing == []


def test_operator_keeps_the_documented_property_names():
    names = {p.identifier for p in rna_properties(bpy.ops.object.weather_stone.get_rna_type())}
    assert {"resolution", "radius", "iterations", "seed", "keep_original", "material_source", "image_folder",
            "minerals", "smoothing", "target_faces"} <= names
    options = bpy.types.OBJECT_OT_weather_stone.bl_options
    assert {'REGISTER', 'UNDO'} <= options


def test_scene_settings_default_to_the_core_minerals(ext):
    defaults = ext.core.DEFAULT_MINERALS
    minerals = bpy.context.scene.stone_weathering.minerals
    assert [m.name for m in minerals] == [d.name for d in defaults]
    for m, d in zip(minerals, defaults):
        assert (m.lower, m.upper, m.radius_scale, m.spread_scale) == pytest.approx(
            (d.lower, d.upper, d.radius_scale, d.spread_scale))
        assert tuple(m.colour) == pytest.approx(d.colour)


# --- presets --------------------------------------------------------------------------------------------

def preset_file(name):
    for directory in bpy.utils.preset_paths("stone_weathering"):
        path = os.path.join(directory, name + ".py")
        if os.path.isfile(path):
            return path
    return None


def apply_preset(path):
    return bpy.ops.script.execute_preset(filepath=path, menu_idname="STONE_WEATHERING_MT_presets")


def test_shipped_presets_are_on_blenders_preset_path():
    for name in SHIPPED:
        path = preset_file(name)
        assert path is not None, name
        assert os.path.realpath(path).startswith(os.path.realpath(str(ROOT / "presets")))
    assert bpy.types.STONE_WEATHERING_MT_presets.preset_subdir == "stone_weathering"


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_each_shipped_preset_applies_and_weathers(name, settings):
    settings.minerals.clear()
    assert apply_preset(preset_file(name)) == {'FINISHED'}
    assert settings.material_source == SHIPPED[name]
    assert len(settings.minerals) >= 2
    assert settings.resolution == 24  # presets leave job size alone
    settings.resolution = 16
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    assert "Cube_weathered" in bpy.data.objects


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_each_shipped_preset_weathers_visibly_beyond_the_opening(ext, name, settings):
    # A preset must look like its stone on the default cube at the default resolution: its minerals and
    # grain size have to dig pits the plain opening does not (a preset that only rounds is a bug).
    from scipy.spatial import cKDTree

    core = ext.core
    apply_preset(preset_file(name))
    settings.resolution = 128
    s = ext.operators.properties.weather_settings(settings)
    v = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-0.6, 0.6)])
    t = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    weathered = core.weather_mesh(v, t, s)
    # One mineral at the averaged radius with no spread: the engine's guarantee makes that the opening.
    opening = core.weather_mesh(v, t, dataclasses.replace(
        s, minerals=(core.MineralSpec("all", 0.0, 1.0, 1.0, 0.0),)))
    h = weathered.stats["voxel_size"]
    away, _ = cKDTree(opening.vertices).query(weathered.vertices)
    print(f"{name}: {np.mean(away > 0.5 * h):.1%} of the surface departs from the opening")
    assert np.mean(away > 0.5 * h) > 0.05


def test_brick_wall_preset_gives_the_joints_to_the_mortar(ext, settings):
    apply_preset(preset_file("brick_wall"))
    s = ext.operators.properties.weather_settings(settings)
    joint, brick = ext.core.material.procedural.MORTAR_MAX / 2, 0.6
    names = [m.name for m in s.minerals]
    index = ext.core.weathering.minerals.mineral_index(np.array([joint, brick]), ext.core.job.units.core_minerals(s))
    assert names[index[0]] == "mortar" and names[index[1]] != "mortar"
    mortar = next(m for m in s.minerals if m.name == "mortar")
    assert all(mortar.radius_scale > m.radius_scale for m in s.minerals if m is not mortar)


def test_a_saved_preset_restores_the_settings_and_can_be_removed(settings):
    settings.material_source = 'NOISE'
    settings.radius = 2.5
    settings.octaves = 7
    settings.minerals[1].name = "custom"
    settings.minerals[1].colour = (0.1, 0.2, 0.3)
    assert bpy.ops.stone_weathering.preset_add(name="My Stone") == {'FINISHED'}
    path = preset_file("My_Stone")
    assert path is not None and path.startswith(bpy.utils.user_resource('SCRIPTS'))

    apply_preset(preset_file("granite"))
    assert settings.material_source == 'GRAINS'
    apply_preset(path)
    assert (settings.material_source, settings.radius, settings.octaves) == ('NOISE', 2.5, 7)
    assert settings.minerals[1].name == "custom"
    assert tuple(settings.minerals[1].colour) == pytest.approx((0.1, 0.2, 0.3))

    assert bpy.ops.stone_weathering.preset_add(name="My_Stone", remove_name=True) == {'FINISHED'}
    assert preset_file("My_Stone") is None


def odd_settings(ext, settings, variant):
    """Set every setting to an unusual value, a different one for each variant (0 or 1)."""
    for name in ext.operators.properties.SETTING_NAMES:
        if name == "minerals":
            continue
        prop = settings.bl_rna.properties[name]
        if prop.type == 'BOOLEAN':
            value = bool(variant)
        elif prop.type == 'ENUM':
            value = [item.identifier for item in prop.enum_items][-1 - variant]
        elif prop.type == 'STRING':
            value = f"/odd{variant}/"
        else:
            lo, hi = max(prop.soft_min, prop.hard_min), min(prop.soft_max, prop.hard_max)
            value = lo + (0.137, 0.731)[variant] * (hi - lo)
            value = round(value) if prop.type == 'INT' else value
            value = (value,) * prop.array_length if prop.array_length else value
        setattr(settings, name, value)
    settings.minerals.clear()
    for n in range(1 + 3 * variant):
        mineral = settings.minerals.add()
        mineral.name, mineral.lower, mineral.upper = f"odd {n}", n / 4, (n + 1) / 4
        mineral.radius_scale, mineral.colour = 3.3 + variant, (0.1, 0.9, 0.1 * variant)
    settings.active_mineral_index = len(settings.minerals) - 1


def snapshot(ext, settings, names):
    plain = ext.operators.properties.plain_value
    values = {name: plain(getattr(settings, name)) for name in names if name != "minerals"}
    values["minerals"] = [tuple(plain(getattr(m, f)) for f in ext.operators.properties.MINERAL_FIELDS)
                          for m in settings.minerals]
    values["active_mineral_index"] = settings.active_mineral_index
    return values


@pytest.mark.parametrize("name", sorted(SHIPPED) + ["saved"])
def test_a_preset_sets_every_stone_setting_whatever_was_set_before(ext, name, settings):
    # Choosing a preset must give the same stone whatever the panel showed before; only the job's own
    # settings (resolution, seed, ...) stay as they were.
    presets = ext.operators.presets
    if name == "saved":
        settings.drop_fragments, settings.interpolate, settings.octaves = 0.2, True, 9
        assert bpy.ops.stone_weathering.preset_add(name="Saved Stone") == {'FINISHED'}
        path = preset_file("Saved_Stone")
    else:
        path = preset_file(name)
    written = [n for n in ext.operators.properties.SETTING_NAMES if n not in presets.NOT_IN_PRESETS]
    results = []
    for variant in (0, 1):
        odd_settings(ext, settings, variant)
        before = snapshot(ext, settings, presets.NOT_IN_PRESETS)
        assert apply_preset(path) == {'FINISHED'}
        results.append(snapshot(ext, settings, written))
        kept = snapshot(ext, settings, presets.NOT_IN_PRESETS)
        assert {k: kept[k] for k in presets.NOT_IN_PRESETS} == {k: before[k] for k in presets.NOT_IN_PRESETS}
    survivors = sorted(k for k in results[0] if results[0][k] != results[1][k])
    assert survivors == []
    if name == "saved":
        assert (results[0]["drop_fragments"], results[0]["interpolate"], results[0]["octaves"]) == (
            pytest.approx(0.2), True, 9)


def test_shipped_presets_are_what_make_presets_writes():
    from scripts import make_presets

    assert set(make_presets.PRESETS) == set(SHIPPED)
    for name, text in make_presets.preset_texts().items():
        assert open(preset_file(name), encoding="utf-8").read() == text, (
            f"{name}.py is out of date: run scripts/make_presets.py")


def test_shipped_presets_cannot_be_overwritten(settings):
    original = open(preset_file("granite"), encoding="utf-8").read()
    settings.radius = 9.0
    assert bpy.ops.stone_weathering.preset_add(name="granite") == {'CANCELLED'}
    assert os.path.realpath(preset_file("granite")).startswith(os.path.realpath(str(ROOT)))
    assert open(preset_file("granite"), encoding="utf-8").read() == original


# --- mineral list ---------------------------------------------------------------------------------------

def intervals(settings):
    return [(round(m.lower, 4), round(m.upper, 4)) for m in settings.minerals]


def test_adding_a_mineral_splits_the_selected_interval(settings):
    settings.active_mineral_index = 1
    bpy.ops.stone_weathering.mineral_add()
    assert intervals(settings) == [(0.0, 0.45), (0.45, 0.625), (0.625, 0.8), (0.8, 1.0)]
    assert settings.active_mineral_index == 2


def test_removing_a_mineral_gives_its_interval_to_a_neighbour(settings):
    settings.active_mineral_index = 1
    bpy.ops.stone_weathering.mineral_remove()
    assert intervals(settings) == [(0.0, 0.8), (0.8, 1.0)]
    settings.active_mineral_index = 0
    bpy.ops.stone_weathering.mineral_remove()
    assert intervals(settings) == [(0.0, 1.0)]
    with pytest.raises(RuntimeError, match="at least one mineral"):
        bpy.ops.stone_weathering.mineral_remove()


def test_reset_restores_the_default_minerals(settings):
    settings.minerals.clear()
    bpy.ops.stone_weathering.minerals_reset()
    assert [m.name for m in settings.minerals] == ["hard", "medium", "fragile"]


def test_edited_tables_stay_valid_for_the_operator(settings):
    settings.active_mineral_index = 2
    bpy.ops.stone_weathering.mineral_add()
    settings.active_mineral_index = 0
    bpy.ops.stone_weathering.mineral_remove()
    assert bpy.ops.object.weather_stone() == {'FINISHED'}


def test_the_mineral_list_shows_each_interval_and_radius_in_a_few_characters(ext, settings):
    # The default sidebar leaves a list row about 100 px for the numbers; "0.00–0.45 ×1.00" did not fit.
    lists = ext.ui.lists
    for name in [None] + sorted(SHIPPED):
        if name:
            apply_preset(preset_file(name))
        for mineral in settings.minerals:
            text = lists.mineral_summary(mineral)
            interval, radius = text.split(" ×")
            lower, upper = interval.split("–")
            assert float(lower) == pytest.approx(mineral.lower, abs=0.005)
            assert float(upper) == pytest.approx(mineral.upper, abs=0.005)
            assert float(radius) == pytest.approx(mineral.radius_scale, abs=0.005)
            assert len(text) <= 14, text
        assert lists.summary_units(settings.minerals) <= 4.5


# --- the panel's estimate -------------------------------------------------------------------------------

def test_panel_estimate_follows_the_active_object_and_settings(ext, settings):
    estimate, budget = ext.operators.inputs.active_estimate(bpy.context)
    assert max(estimate.grid_shape) >= settings.resolution
    assert estimate.peak_bytes > 0 and estimate.seconds > 0
    settings.resolution = 48
    bigger, _ = ext.operators.inputs.active_estimate(bpy.context)
    assert bigger.peak_bytes > estimate.peak_bytes
    voxels = [a * b * c for a, b, c in (estimate.grid_shape, bigger.grid_shape)]
    assert voxels[1] > 4 * voxels[0]


def test_panel_estimate_flags_a_job_over_the_memory_limit(ext, settings, monkeypatch):
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", "1000")
    estimate, budget = ext.operators.inputs.active_estimate(bpy.context)
    assert budget == 1000 and estimate.peak_bytes > budget


def test_panel_estimate_is_empty_without_an_active_mesh(ext):
    bpy.context.view_layer.objects.active = bpy.data.objects["Camera"]
    assert ext.operators.inputs.active_estimate(bpy.context) is None


def test_memory_helper_reports_available_memory(ext):
    available = ext.core.job.memory.available_bytes()
    assert available is None or available > 16 * 1024 * 1024


# --- registration ---------------------------------------------------------------------------------------

def test_disable_removes_everything_and_enable_brings_it_back(ext):
    module = ext.__name__
    assert bpy.ops.preferences.addon_disable(module=module) == {'FINISHED'}
    assert not hasattr(bpy.types, "VIEW3D_PT_stone_weathering")
    assert not hasattr(bpy.types.Scene, "stone_weathering")
    assert "weather_stone" not in dir(bpy.ops.object)
    shipped = os.path.realpath(str(ROOT / "presets"))
    assert not any(os.path.realpath(p).startswith(shipped) for p in bpy.utils.preset_paths("stone_weathering"))
    assert bpy.ops.preferences.addon_enable(module=module) == {'FINISHED'}
    assert hasattr(bpy.types, "VIEW3D_PT_stone_weathering")
    assert bpy.ops.object.weather_stone.poll()


def test_the_memory_preference_never_promises_more_than_is_available(ext, monkeypatch):
    memory = ext.core.job.memory
    free = 100 * memory.MIB
    assert memory.memory_limit(50, free) == 50 * memory.MIB
    assert memory.memory_limit(500, free) == free
    assert memory.memory_limit(0, free) == free
    assert memory.memory_limit(50, None) == 50 * memory.MIB  # platform cannot say: trust the preference
    monkeypatch.setenv(memory.LIMIT_ENV, str(300 * memory.MIB))
    assert memory.memory_limit(50, free) == 300 * memory.MIB


def test_a_results_recorded_settings_can_be_loaded_back_into_the_panel(settings):
    settings.seed = 11
    settings.material_source = 'NOISE'
    bpy.ops.object.weather_stone()
    settings.seed = 0
    settings.material_source = 'GRAINS'
    settings.minerals.clear()
    assert bpy.ops.stone_weathering.use_recorded_settings() == {'FINISHED'}
    assert (settings.seed, settings.material_source) == (11, 'NOISE')
    assert [m.name for m in settings.minerals] == ["hard", "medium", "fragile"]
    assert settings.source == ""  # the panel's settings stay the scene's, not a result's record


def test_loading_recorded_settings_explains_itself_on_an_ordinary_object():
    with pytest.raises(RuntimeError, match="not made by Weather Stone"):
        bpy.ops.stone_weathering.use_recorded_settings()


# --- what the panels draw -------------------------------------------------------------------------------

class RecordingLayout:
    """Stands in for a UILayout (there is no window to draw in): records which settings are drawn, with
    every collapsible section open."""

    def __init__(self, drawn=None):
        self.drawn = [] if drawn is None else drawn

    def prop(self, holder, name, **_kw):
        self.drawn.append((holder, name))

    def panel(self, *_args, **_kw):
        return self, self

    def __getattr__(self, _name):  # row, column, box, label, operator, template_list, ...
        return lambda *_a, **_kw: RecordingLayout(self.drawn)


def drawn_settings(draw, holder):
    layout = RecordingLayout()
    draw(layout)
    return {name for owner, name in layout.drawn if owner == holder}


@pytest.mark.parametrize("kind", ['GRAINS', 'STRATA', 'BRICKS', 'NOISE', 'IMAGE_STACK'])
def test_the_redo_panel_offers_every_setting_the_sidebar_does(ext, kind, settings):
    settings.material_source = kind
    sidebar = drawn_settings(
        lambda layout: bpy.types.VIEW3D_PT_stone_weathering.draw(type("Panel", (), {"layout": layout})(),
                                                                  bpy.context), settings)
    operator = type("Operator", (), vars(ext.operators.properties.settings_holder(settings)))()
    redo = drawn_settings(
        lambda layout: bpy.types.OBJECT_OT_weather_stone.draw(setattr(operator, "layout", layout) or operator,
                                                               bpy.context), operator)
    assert {"radius", "material_source", "auto_correlation", "correlation_length", "drop_fragments"} <= sidebar
    assert set(ext.ui.settings.MATERIAL_FIELDS[kind]) <= sidebar
    assert redo == sidebar


class SectionLayout(RecordingLayout):
    """A RecordingLayout that also notes the collapsible section each setting is drawn in."""

    def __init__(self, drawn=None, section="job"):
        super().__init__(drawn)
        self.section = section

    def prop(self, holder, name, **_kw):
        self.drawn.append((self.section, name))

    def panel(self, idname, **_kw):
        inner = SectionLayout(self.drawn, idname.removeprefix("stone_weathering_").replace("direct", "where"))
        return inner, inner

    def __getattr__(self, _name):
        return lambda *_a, **_kw: SectionLayout(self.drawn, self.section)


@pytest.mark.parametrize("mode", ['MORPHOLOGICAL', 'SPHEROIDAL', 'CAVERNOUS'])
def test_each_setting_is_drawn_in_its_schema_section(ext, settings, mode):
    """Over every material and mode, the sidebar draws each setting once, in the section core.schema gives it
    (docs/settings.md says which), and only where its mode or material uses it."""
    schema = ext.core.schema
    settings.mode = mode
    seen = {}
    for kind in schema.setting("material_source").ids:
        settings.material_source = kind
        layout = SectionLayout()
        bpy.types.VIEW3D_PT_stone_weathering.draw(type("Panel", (), {"layout": layout})(), bpy.context)
        drawn = [(section, name) for section, name in layout.drawn if name in schema.WEATHER_NAMES]
        names = [name for _section, name in drawn]
        assert len(names) == len(set(names)), names
        shown = {name for name in schema.WEATHER_NAMES if schema.setting(name).shown_for is None
                 or getattr(settings, schema.setting(name).shown_for[0]) in schema.setting(name).shown_for[1]}
        assert set(names) == shown - {"minerals"}, kind  # the table is drawn as a list
        seen.update(drawn and {name: section for section, name in drawn})
    assert seen == {name: schema.setting(name).section for name in seen}
