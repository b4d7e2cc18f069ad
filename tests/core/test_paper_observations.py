"""The paper's §4 observations, asserted with measurements on a smaller bell (core only, no bpy).

The bell is ``core.volume.shapes.bell(N)`` with N = 128 instead of 230; every radius is scaled by N / 230 so the
features keep the proportions the paper relies on (handle thinner than the SE, band and wall thicker).

Definitions used (honest, measurable stand-ins for the paper's visual statements):

- *rounds corners*: the voxels of a sharp convex edge (the bell's lip, a box's corners) are removed while
  voxels in the middle of flat faces stay.
- *removes the handle / keeps the band*: voxel counts in the handle's and the band's regions.
- *inside the opening*: weathered ⊂ opened, voxel for voxel (the paper's weathering(A, E) ⊂ opening(A, E)).
- *rougher*: larger surface area (marching-cubes area of the voxel surface) for the same or smaller volume.
- *pits*: local concavities — the voxels a closing with a radius-2 ball would fill (closing(V) \\ V), counted
  as connected components; the opening only has the concavities of the bell's own shape (the band's
  junctions), the weathered bell has many more, and its surface sits ≥ 2 voxels below the opening's.
- *each iteration removes more*: volumes strictly decreasing and nested.
- *mortar recedes more than bricks*: in the castle wall, the fraction of the original's outer voxel layers
  removed is larger in mortar voxels than in brick voxels; the top and the window frame lose more than the
  flat middle of the face.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi

from core.volume.grid import Grid
from core.volume.morphology import ball, opening
from core.volume.shapes import bell
from core.weathering.minerals import Mineral
from core.weathering.opening import weather

N = 128
S = N / 230.0
R_OPEN = 6.0 * S  # the paper's radius-6 ball at 230³
SPREAD = 2.0 * S  # the paper's 2-voxel perturbation
R_ITER = 4.0 * S  # §4.2: radius 4
C = (N - 1) / 2.0
TOP, BOTTOM = 175 * S, 20 * S  # core.volume.shapes.bell's crown and lip heights


def _grains(shape, feature_voxels=12.0 * S, seed=0):
    """The bell's material: mineral grains 12 voxels across at 230³ (two SE radii, as the main job uses:
    grains much smaller than the SE are papered over by the dilation), values in [0, 1]."""
    from core.material.field import MaterialField
    from core.settings import MaterialSource

    grid = Grid((0.0, 0.0, 0.0), 1.0, shape)
    source = MaterialSource(kind="grains", scale=feature_voxels)
    m = np.asarray(MaterialField(grid, source).volume(), dtype=np.float32)
    assert m.shape == tuple(shape)
    return m


def _minerals(radius, spread):
    # Interval widths weight the radii to an average of 1 × radius for uniform material values.
    return [
        Mineral("quartz", 0.0, 0.40, 0.75 * radius, spread),
        Mineral("feldspar", 0.40, 0.75, 1.00 * radius, spread),
        Mineral("mica", 0.75, 1.0, 1.40 * radius, spread),
    ]


def _area(volume):
    from skimage.measure import marching_cubes, mesh_surface_area

    v, f, _, _ = marching_cubes(np.pad(volume, 1).astype(np.float32), 0.5)
    return mesh_surface_area(v, f)


def _concavities(volume, radius=2):
    b = ball(radius) + radius
    se = np.zeros((2 * radius + 1,) * 3, dtype=bool)
    se[tuple(b.T)] = True
    pad = radius + 2
    closed = ndi.binary_closing(np.pad(volume, pad), se)[pad:-pad, pad:-pad, pad:-pad]
    cav = closed & ~volume
    _, count = ndi.label(cav)
    return int(cav.sum()), int(count)


def _profile(t):
    return (48 + 22 * t + 32 * t**5) * S  # core.volume.shapes.bell's outer radius (t = 0 crown, 1 lip)


def _regions():
    i, j, k = np.ogrid[:N, :N, :N]
    rho = np.sqrt((i - C) ** 2 + (j - C) ** 2)
    handle = np.broadcast_to(k > TOP + 20 * S + 1, (N, N, N))  # everything above the domed crown
    band_z = BOTTOM + 0.3 * (TOP - BOTTOM)
    band_r = _profile(np.clip((TOP - band_z) / (TOP - BOTTOM), 0.0, 1.0))
    band = (np.abs(k - band_z) <= 8 * S) & (rho > band_r + 1.0)  # the protruding part of the band
    lip_r = _profile(1.0)  # outer radius at the lip
    lip_edge = (k <= BOTTOM + 1.0) & (rho >= lip_r - 1.5)  # the sharp outer edge of the lip
    return handle, band, lip_edge


@pytest.fixture(scope="module")
def bell_volumes():
    a = bell(N)
    m = _grains(a.shape)
    o = opening(a, ball(R_OPEN))
    w = weather(a, m, _minerals(R_OPEN, SPREAD), R_OPEN, seed=0)
    return a, m, o, w


# ------------------------------------------------------------------------------------ §4.1 opening

def test_opening_rounds_corners_of_a_box():
    a = np.zeros((40, 40, 40), dtype=bool)
    a[5:35, 5:35, 5:35] = True
    o = opening(a, ball(5))
    assert not o[5, 5, 5] and not o[34, 34, 34], "cube corners survive the opening"
    assert not o[5, 5, 20], "a cube edge survives the opening"
    assert o[5, 20, 20] and o[20, 20, 34], "the middle of a face was removed"
    assert (o & ~a).sum() == 0


def test_opening_rounds_the_lip_removes_the_handle_keeps_the_band(bell_volumes):
    a, _m, o, _w = bell_volumes
    handle, band, lip_edge = _regions()
    assert (a & handle).sum() > 100, "the test's handle region misses the bell's handle"
    assert (o & handle).sum() == 0, "the opening left part of the small top handle"
    band_before, band_after = int((a & band).sum()), int((o & band).sum())
    assert band_before > 500
    assert band_after > 0.6 * band_before, f"the opening removed the band ({band_after}/{band_before} kept)"
    edge_before, edge_after = int((a & lip_edge).sum()), int((o & lip_edge).sum())
    assert edge_before > 100
    assert edge_after < 0.5 * edge_before, f"the lip's edge is not rounded ({edge_after}/{edge_before} kept)"
    assert (o & ~a).sum() == 0 and o.sum() < a.sum()


# --------------------------------------------------------------------------------- §4.1 weathering

def test_weathering_stays_inside_the_opening(bell_volumes):
    _a, _m, o, w = bell_volumes
    assert (w & ~o).sum() == 0
    assert w.sum() < o.sum()


def test_weathering_is_rougher_than_the_opening(bell_volumes):
    _a, _m, o, w = bell_volumes
    assert w.sum() <= o.sum()
    area_o, area_w = _area(o), _area(w)
    assert area_w > 1.01 * area_o, f"weathered area {area_w:.0f} not above the opening's {area_o:.0f}"


def test_weathering_makes_pits(bell_volumes):
    _a, _m, o, w = bell_volumes
    cav_o, count_o = _concavities(o)
    cav_w, count_w = _concavities(w)
    assert count_w > 1.5 * count_o and cav_w > 1.3 * cav_o, (
        f"weathered concavities {count_w} ({cav_w} voxels) vs opening {count_o} ({cav_o} voxels)")
    depth = ndi.distance_transform_edt(o)  # how far below the opening's surface a removed voxel lies
    removed = o & ~w
    assert depth[removed].max() >= 2.0, "weathering never digs 2 voxels below the opening"


def test_weathering_keeps_the_band_partially_eroded(bell_volumes):
    a, _m, o, w = bell_volumes
    _h, band, _l = _regions()
    kept_o, kept_w = int((o & band).sum()), int((w & band).sum())
    assert 0.3 * (a & band).sum() < kept_w < kept_o


def test_weathering_differs_from_opening_only_by_chance(bell_volumes):
    a, m, o, w = bell_volumes
    same = weather(a, m, _minerals(R_OPEN, SPREAD), R_OPEN, seed=0)
    other = weather(a, m, _minerals(R_OPEN, SPREAD), R_OPEN, seed=1)
    assert np.array_equal(same, w)
    assert not np.array_equal(other, w)
    uniform = [Mineral(n, lo, hi, R_OPEN, 0.0) for n, lo, hi in ((("a", 0.0, 0.5)), ("b", 0.5, 1.0))]
    assert np.array_equal(weather(a, m, uniform, R_OPEN), o), "uniform minerals should give the opening"


# ---------------------------------------------------------------------------------------- §4.2

def test_each_iteration_removes_more(bell_volumes):
    a, m, _o, _w = bell_volumes
    minerals = _minerals(R_ITER, SPREAD)
    previous, volumes = a, [int(a.sum())]
    for k in range(1, 6):
        v = weather(a, m, minerals, R_ITER, seed=0, iterations=k)
        assert (v & ~previous).sum() == 0, f"iteration {k} is not inside iteration {k - 1}"
        volumes.append(int(v.sum()))
        previous = v
    assert all(b < c for b, c in zip(volumes[1:], volumes[:-1])), volumes
    # The opening is idempotent; weathering keeps transforming (§4.2).
    o = opening(a, ball(R_ITER))
    assert np.array_equal(opening(o, ball(R_ITER)), o)


# ---------------------------------------------------------------------------------------- §4.3

def _castle(brick=(8, 8, 6), mortar=2.0):
    """A wall 96 voxels long, 26 deep, 80 tall with a window and four merlons; bricks 8×8×6 voxels."""
    from core.material.field import MaterialField
    from core.settings import MaterialSource

    nx, ny, nz = 104, 34, 92
    a = np.zeros((nx, ny, nz), dtype=bool)
    a[4:100, 4:30, 4:76] = True  # wall body
    for x0 in range(4, 100, 24):  # merlons: 12 voxels of every 24 along the top
        a[x0:x0 + 12, 4:30, 76:88] = True
    window = (slice(40, 64), slice(0, ny), slice(30, 56))
    a[window] = False
    grid = Grid((0.0, 0.0, 0.0), 1.0, a.shape)
    source = MaterialSource(kind="bricks", brick_size=tuple(float(b) for b in brick),
                                     mortar=float(mortar), bond_offset=0.5)
    m = np.asarray(MaterialField(grid, source).volume(), dtype=np.float32)
    return a, m, window


def test_castle_mortar_recedes_more_than_bricks():
    a, m, window = _castle()
    from core.material.procedural import MORTAR_MAX

    # As the main job: the SE radius is the bricks', mortar erodes with 2.5 times that, both ± 0.3 ×.
    radius = 2.0
    minerals = [Mineral("mortar", 0.0, MORTAR_MAX, 2.5 * radius, 0.3 * radius),
                Mineral("brick", MORTAR_MAX, 1.0, 1.0 * radius, 0.3 * radius)]
    w = weather(a, m, minerals, radius, seed=0)
    assert (w & ~a).sum() == 0
    depth = ndi.distance_transform_edt(np.pad(a, 1))[1:-1, 1:-1, 1:-1]
    skin = a & (depth <= 3)  # the original's outer three voxel layers
    removed = skin & ~w
    mortar = m < MORTAR_MAX
    assert 0.1 < mortar[a].mean() < 0.7, mortar[a].mean()
    frac_mortar = removed[mortar].sum() / max(1, skin[mortar].sum())
    frac_brick = removed[~mortar].sum() / max(1, skin[~mortar].sum())
    assert frac_mortar > 1.5 * frac_brick, f"mortar lost {frac_mortar:.2f} of its skin, bricks {frac_brick:.2f}"

    # Top and window frame are weather-beaten: they lose more than the flat middle of the front face.
    front = skin.copy()
    front[:, 8:, :] = False  # the front face's skin (y < 8)
    top = front.copy(); top[:, :, :70] = False
    frame = np.zeros_like(front)
    frame[36:68, :, 26:60] = True
    frame &= front
    flat = np.zeros_like(front)
    flat[8:32, :, 8:24] = True  # away from edges, window and top
    flat &= front

    def loss(region):
        return removed[region].sum() / max(1, region.sum())

    assert loss(top) > 1.2 * loss(flat), (loss(top), loss(flat))
    assert loss(frame) > 1.2 * loss(flat), (loss(frame), loss(flat))
