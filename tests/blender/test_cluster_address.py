"""The add-on preference Cluster Address through the operator, in the real bpy module: an address that is
not a scheduler's is a one-line refusal (not Dask's traceback), and a dense job runs here without
connecting, while a job in tiles is refused in one line when no scheduler is there.

Only loopback addresses: a port nothing listens on, or one this test listens on and never answers.
"""
from __future__ import annotations

import re
import socket

import bpy
import pytest

from scripts import blender_setup


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


def test_a_dense_job_runs_here_without_connecting_to_an_unreachable_cluster(settings, state, cluster_address):
    # A port that takes connections and never answers: any attempt to reach a scheduler there lands in its
    # backlog and is counted; none can succeed.
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(64)
        for address in (f"tcp://127.0.0.1:{silent.getsockname()[1]}", f"tcp://127.0.0.1:{free_port()}"):
            cluster_address(address)
            bpy.ops.object.select_all(action='DESELECT')
            cube = bpy.data.objects["Cube"]
            cube.select_set(True)
            bpy.context.view_layer.objects.active = cube
            assert bpy.ops.object.weather_stone() == {'FINISHED'}
            result = bpy.data.objects["Cube_weathered"]
            assert len(result.data.polygons) > 100
            bpy.data.objects.remove(result)
        silent.setblocking(False)
        with pytest.raises(BlockingIOError):
            silent.accept()  # nothing tried to connect


def test_a_tiled_job_with_an_unreachable_cluster_is_refused_in_one_line(ext, settings, state, cluster_address,
                                                                       monkeypatch):
    # A budget the dense job exceeds and its tiles fit (as tests/blender/test_operator.py's tiled job): the
    # operator runs it in tiles, which go to the cluster.
    settings.resolution = 128
    lower, upper = (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)
    core_settings = ext.operators.properties.weather_settings(settings)
    budget = ext.core.estimate(lower, upper, core_settings, budget=2**40).peak_bytes - 1
    assert ext.core.estimate(lower, upper, core_settings, budget=budget).peak_bytes <= budget
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", str(budget))
    port = free_port()
    cluster_address(f"tcp://127.0.0.1:{port}")
    message = refused(state, "cannot connect")
    assert message == (f"'Cube': cannot connect to the cluster at tcp://127.0.0.1:{port}: nothing listens on port "
                       f"{port} there (connection refused); check the address and that its scheduler runs, or "
                       "clear it to run here")
