"""The engine the file command runs on: `core` in a checkout (tests, scripts, the batch), the extension's own
`core` inside Blender. The one place that tells the two apart; the rest of command/ imports from here."""
if "." in __package__:
    from ..core import schema
    from ..core.settings import (DEFAULT_MINERALS, MIN_TILE, MaterialSource, MineralSpec, WeatherSettings,
                                 standard_joints)
else:
    from core import schema
    from core.settings import (DEFAULT_MINERALS, MIN_TILE, MaterialSource, MineralSpec, WeatherSettings,
                               standard_joints)

__all__ = ["DEFAULT_MINERALS", "MIN_TILE", "MaterialSource", "MineralSpec", "WeatherSettings", "schema",
           "standard_joints"]
