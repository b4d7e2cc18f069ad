"""When a skipped test counts as a failure: under ``STONE_WEATHERING_STRICT`` (``scripts/dev.py test`` sets
it to 1) or ``CI`` set to anything that does not say no. CI services set ``CI=true``, but others and
people write ``CI=1`` or ``CI=yes``; a run that means to be strict must not pass on less than it claims
because of how the variable was spelled."""
from __future__ import annotations

import os

OFF = ("", "0", "false", "no", "off", "n")


def _on(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() not in OFF


STRICT = _on("STONE_WEATHERING_STRICT") or _on("CI")
