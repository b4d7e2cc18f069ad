"""Joint sets (issue 24; the paper's §5 "anisotropy due to ... joints"): families of parallel fractures laid
over any material, whose voxels carry their own, weak, mineral value, so the weathering opens the stone into
blocks along them.

A set is the planes p·n = (k + δ_k) · spacing for every whole k, with n its unit normal and δ_k a hashed
offset in [−jitter/2, jitter/2) per plane (so neighbouring joints are not evenly spaced, and two sets with
the same spacing do not line up); a point lies in the joint when it is within width/2 of the nearest plane.
Like the other materials it is a deterministic function of world position and a seed (the job's seed plus
the set's own), built on core.material.noise's hashes: two objects or two tiles see the same joints.
Point and tensor-grid forms give the same values bit for bit (the same float64 operations per point).
"""
from __future__ import annotations

import numpy as np

from ..errors import WeatheringError, finite_number, positive_number
from .coordinates import check_points
from .noise import hash_uniform
from .procedural import check_normal

#: Three families at most, as in nature (two or three sets of fractures).
MAX_JOINT_SETS = 3
_S_JOINT = 0x4D40  # + set index


def check_joint_sets(joints, voxel_size=None):
    """Each set as (unit normal, spacing, jitter, width, seed), refused with a WeatheringError otherwise;
    with `voxel_size`, a width under a voxel is widened to one voxel (the voxel centres would miss a thinner
    joint, and a preset's joints should show at any resolution)."""
    joints = tuple(joints or ())
    if len(joints) > MAX_JOINT_SETS:
        raise WeatheringError(f"at most {MAX_JOINT_SETS} joint sets, got {len(joints)}")
    out = []
    for i, j in enumerate(joints, 1):
        n = check_normal(j.normal)
        spacing = positive_number(f"joint set {i}: spacing", j.spacing)
        jitter = finite_number(f"joint set {i}: jitter", j.jitter, minimum=0)
        if jitter >= 1:
            raise WeatheringError(f"joint set {i}: jitter is a fraction of the spacing below 1, got {j.jitter!r}")
        width = positive_number(f"joint set {i}: width", j.width)
        if width >= spacing:
            raise WeatheringError(f"joint set {i}: the width {width:g} must be below the spacing {spacing:g}")
        if voxel_size is not None:
            width = max(width, float(voxel_size))
            if width >= spacing:
                raise WeatheringError(f"joint set {i}: the joints, at least a voxel ({voxel_size:g}) wide, fill "
                                      f"their spacing {spacing:g}; space them wider or raise the resolution")
        out.append((n, spacing, jitter, width, int(j.seed)))
    return tuple(out)


def _in_set(s, spacing, jitter, width, seed, index):
    """Whether the plane coordinate s lies within width/2 of a plane of the set."""
    base = np.floor(s / spacing).astype(np.int64)
    half = 0.5 * width
    hit = np.zeros(s.shape, bool)
    # |δ| < ½: plane k lies in (k − ½, k + ½) spacings and the width is below a spacing, so only the planes
    # of base and base + 1 can be within width/2 of s (the others are over half a spacing away)
    for dk in (0, 1):
        k = base + dk
        offset = jitter * (hash_uniform(k, seed=seed, stream=_S_JOINT + index) - 0.5)
        hit |= np.abs(s - (k + offset) * spacing) < half
    return hit


def joint_mask(points, sets, seed: int) -> np.ndarray:
    """bool (...) for world points (..., 3): inside a joint of any checked set (``check_joint_sets``)."""
    p = check_points(points)
    out = np.zeros(p.shape[:-1], bool)
    for index, (n, spacing, jitter, width, own) in enumerate(sets):
        s = (p[..., 0] * n[0] + p[..., 1] * n[1]) + p[..., 2] * n[2]
        out |= _in_set(s, spacing, jitter, width, seed + own, index)
    return out


def joint_mask_on_axes(xs, ys, zs, sets, seed: int) -> np.ndarray:
    """joint_mask on the tensor grid xs × ys × zs, bit for bit."""
    out = np.zeros((len(xs), len(ys), len(zs)), bool)
    for index, (n, spacing, jitter, width, own) in enumerate(sets):
        s = (xs[:, None, None] * n[0] + ys[None, :, None] * n[1]) + zs[None, None, :] * n[2]
        out |= _in_set(s, spacing, jitter, width, seed + own, index)
    return out


def with_joints(on_axes, at_points, sets, value: float, seed: int):
    """A material's evaluators with the joints laid over them: joint voxels take `value`."""
    v = np.float32(value)

    def joined_axes(xs, ys, zs):
        return np.where(joint_mask_on_axes(xs, ys, zs, sets, seed), v, on_axes(xs, ys, zs)).astype(np.float32)

    def joined_points(p):
        return np.where(joint_mask(p, sets, seed), v, at_points(p)).astype(np.float32)

    return joined_axes, joined_points


def check_joint_value(value) -> float:
    """The joints' mineral value, a number in [0, 1] (read by the mineral table like any material's)."""
    v = finite_number("joint mineral value", value, minimum=0)
    if v > 1:
        raise WeatheringError(f"the joints' mineral value is a number from 0 to 1, got {value!r}")
    return v
