"""docs/settings.md is what scripts/make_settings_doc.py writes from core.schema, and covers every setting."""
from __future__ import annotations

import importlib.util
from pathlib import Path

from command import options
from core import schema

ROOT = Path(__file__).resolve().parents[2]


def _script():
    spec = importlib.util.spec_from_file_location("make_settings_doc", ROOT / "scripts" / "make_settings_doc.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_committed_reference_is_the_generated_one():
    # Fails when a setting, default, range or option changes without `python scripts/make_settings_doc.py`.
    assert (ROOT / "docs" / "settings.md").read_text(encoding="utf-8") == _script().render()


def test_the_reference_names_every_setting_and_every_option():
    text = (ROOT / "docs" / "settings.md").read_text(encoding="utf-8")
    for setting in (*schema.WEATHER, *schema.SCENE, *schema.COMMAND, *schema.MINERAL, *schema.PREFERENCES):
        assert f"| `{setting.name}` |" in text, setting.name
    for action in options.build_parser()._actions:
        for flag in action.option_strings:
            if flag not in ("-h", "--help"):
                assert f"`{flag}" in text, flag
