"""The add-on preference Cluster Address through the operator, in the real bpy module: an address that is
not a scheduler's is a one-line refusal (not Dask's traceback).
"""
from __future__ import annotations

import re

import bpy
import pytest

from scripts import blender_setup


@pytest.fixture
def cluster_address(scene):
    """Sets the preference; the preferences outlive the test's scene, so it is cleared afterwards."""
    prefs = bpy.context.preferences.addons[blender_setup.MODULE].preferences

    def set_address(address):
        prefs.cluster_address = address

    yield set_address
    prefs.cluster_address = ""


def refused(state, match):
    before = state()
    names = sorted(o.name for o in bpy.data.objects), sorted(m.name for m in bpy.data.meshes)
    with pytest.raises(RuntimeError) as caught:
        bpy.ops.object.weather_stone()
    message = str(caught.value).strip()
    assert message.startswith("Error: ") and "\n" not in message and "Traceback" not in message, message
    assert re.search(match, message), message
    assert state() == before
    assert (sorted(o.name for o in bpy.data.objects), sorted(m.name for m in bpy.data.meshes)) == names
    return message.removeprefix("Error: ")


@pytest.mark.parametrize("address, why", [
    ("tcp://127.0.0.1:notaport", "the port 'notaport' is not a whole number from 1 to 65535"),
    ("not a url", "it has spaces in it"),
])
def test_a_malformed_cluster_address_is_a_one_line_refusal(settings, state, cluster_address, address, why):
    cluster_address(address)
    message = refused(state, "is not a Dask scheduler address")
    assert message == (f"the cluster address {address!r} is not a Dask scheduler address: {why}; give "
                       "scheme://host:port (tcp://127.0.0.1:8786 is a scheduler on this machine), or clear it "
                       "to run here")
