"""A material volume from a stack of cross-section images (the paper's Fig. 7(b)): the stack prepared (grey
levels, 0 = black, 1 = white; shares follow the images; values may reach 1.0), placed over a world box and
read at voxel centres, densely or voxel by voxel with the same values."""
from __future__ import annotations

import numpy as np

from ..errors import WeatheringError
from ..volume.grid import Grid
from .coordinates import axes, check_seed, vector3
from .noise import permute_index

# The hash stream of the per-layer pixel permutation (distinct from the procedural fields').
_S_PERMUTE = 0x4D41
# Rec. 709 luminance weights of red, green and blue.
_LUMA = np.array([0.2126, 0.7152, 0.0722])


def _grey_slice(index: int, img) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] in (1, 3, 4):
        pass
    elif a.ndim != 2:
        raise WeatheringError(
            f"image slice {index} has shape {a.shape}; each slice must be a 2-D grey image (H, W) "
            f"or a colour image (H, W, 3) / (H, W, 4)")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise WeatheringError(f"image slice {index} is empty (shape {a.shape})")
    if a.dtype == np.uint8:
        g = a.astype(np.float64) / 255.0
    elif a.dtype == np.uint16:
        g = a.astype(np.float64) / 65535.0
    elif a.dtype == np.bool_:
        g = a.astype(np.float64)
    elif np.issubdtype(a.dtype, np.floating):
        g = a.astype(np.float64)
        if np.isnan(g).any():
            raise WeatheringError(f"image slice {index} contains NaN values; fill or remove them first")
        g = np.clip(g, 0.0, 1.0)
    else:
        raise WeatheringError(
            f"image slice {index} has pixel type {a.dtype}; use uint8, uint16 or float images")
    if g.ndim == 3:
        if g.shape[2] == 1:
            g = g[:, :, 0]
        else:
            g = g[:, :, :3] @ _LUMA  # Rec. 709 luminance; alpha is ignored
    return g


def prepare_stack(images) -> np.ndarray:
    """(S, H, W) float32 grey stack with row 0 at the *bottom* (y grows upward)."""
    if images is None:
        raise WeatheringError("the image stack is empty: give at least one image slice")
    try:
        imgs = list(images)
    except TypeError:
        raise WeatheringError("images must be a sequence of 2-D arrays") from None
    if not imgs:
        raise WeatheringError("the image stack is empty: give at least one image slice")
    slices = []
    for s, img in enumerate(imgs):
        g = _grey_slice(s, img)
        if slices and g.shape != slices[0].shape:
            raise WeatheringError(
                f"image slice {s} is {g.shape[0]}x{g.shape[1]} pixels (H x W) but slice 0 is "
                f"{slices[0].shape[0]}x{slices[0].shape[1]}; all slices must have the same size")
        slices.append(g)
    return np.stack(slices)[:, ::-1, :].astype(np.float32)


def stack_box(grid: Grid, box_lower, box_upper):
    """(lower, upper) world corners of the box a stack fills: the given corners, each by default the grid's
    full extent (voxel faces included)."""
    h = grid.voxel_size
    o = np.asarray(grid.origin, dtype=np.float64)
    lower = o - 0.5 * h if box_lower is None else vector3("image box lower corner", box_lower)
    upper = o + (np.asarray(grid.shape) - 0.5) * h if box_upper is None else vector3("image box upper corner", box_upper)
    if np.any(upper <= lower):
        raise WeatheringError(
            f"image box must have positive size on every axis, got lower {tuple(lower)} upper {tuple(upper)}")
    return lower, upper


def _pixel_index(coords: np.ndarray, lo: float, hi: float, n: int) -> np.ndarray:
    i = np.floor((coords - lo) / (hi - lo) * n).astype(np.int64)
    return np.clip(i, 0, n - 1)


class StackSampler:
    """Reads an image stack placed over a world box at voxel centres, densely or voxel by voxel, with the
    same values either way.

    Along z each voxel layer takes the nearest slice, or with ``interpolate`` a linear blend of the two
    slices whose centres bracket it (clamped beyond the outermost ones). With ``permute`` the pixels are
    shuffled per voxel layer - keyed on (seed, world lattice z index), not on the image - so a stack of
    fewer images than layers still piles up a freshly permuted slice in every layer, as the paper's
    material volume does, and the same layer gets the same permutation however the grid is cropped.
    """

    def __init__(self, stack: np.ndarray, lower, upper, voxel_size: float, *, permute: bool,
                 interpolate: bool, seed: int):
        self.stack = stack
        self.flat = stack.reshape(stack.shape[0], -1)
        self.lower, self.upper = lower, upper
        self.h = float(voxel_size)
        self.permute, self.interpolate, self.seed = permute, interpolate, seed

    def _along_z(self, zs):
        """Slice indices (s0, s1) and blend weight t (float32) of each z; t is None for the nearest slice."""
        S = self.stack.shape[0]
        if not self.interpolate:
            s0 = _pixel_index(zs, self.lower[2], self.upper[2], S)
            return s0, s0, None
        # Slice s is centred at (s + 0.5) slice thicknesses above the box's bottom.
        u = (zs - self.lower[2]) / (self.upper[2] - self.lower[2]) * S - 0.5
        s0 = np.clip(np.floor(u), 0, S - 1).astype(np.int64)
        t = np.clip(u - s0, 0.0, 1.0).astype(np.float32)
        return s0, np.minimum(s0 + 1, S - 1), t

    def _values(self, pixel, zs):
        """Values at flat pixel indices ``pixel`` of the layers at heights ``zs`` (broadcast together)."""
        s0, s1, t = self._along_z(zs)
        if self.permute:
            layer = np.rint(zs / self.h).astype(np.int64)
            pixel = permute_index(pixel, self.flat.shape[1], layer, seed=self.seed, stream=_S_PERMUTE)
        a = self.flat[s0, pixel]
        if t is None:
            return a
        b = self.flat[s1, pixel]
        # The blend of two values in [0, 1] may round a hair outside; the mineral table reads [0, 1].
        return np.clip(a + t * (b - a), np.float32(0.0), np.float32(1.0))

    def on_axes(self, xs, ys, zs) -> np.ndarray:
        S, H, W = self.stack.shape
        ci = _pixel_index(xs, self.lower[0], self.upper[0], W)
        ri = _pixel_index(ys, self.lower[1], self.upper[1], H)
        if not self.permute and not self.interpolate:
            si = _pixel_index(zs, self.lower[2], self.upper[2], S)
            sub = self.stack[si][:, ri][:, :, ci]  # (nz, ny, nx)
            return np.ascontiguousarray(sub.transpose(2, 1, 0))
        pixel = ri[None, :, None] * W + ci[:, None, None]
        return self._values(pixel, np.asarray(zs)[None, None, :])

    def at_points(self, p: np.ndarray) -> np.ndarray:
        S, H, W = self.stack.shape
        pixel = (_pixel_index(p[:, 1], self.lower[1], self.upper[1], H) * W
                 + _pixel_index(p[:, 0], self.lower[0], self.upper[0], W))
        return self._values(pixel, p[:, 2])


def image_stack(images, grid: Grid, *, box_lower=None, box_upper=None, permute: bool = False,
                interpolate: bool = False, seed: int = 0) -> np.ndarray:
    """A material volume of ``grid.shape`` from a stack of cross-section images (the paper's Fig. 7(b)).

    ``images``: 2-D arrays (H, W) grey or (H, W, 3|4) RGB(A); uint8 (/255), uint16 (/65535), bool or float
    (clipped to [0, 1]); colour becomes Rec. 709 luminance. All slices must be the same size (a mismatch
    is an error, not resampled). The stack fills the world box [box_lower, box_upper] (default: the grid's
    full extent, voxel faces included): slice s along z, rows along y, columns along x. Image row 0 is the
    *top* of a picture, so rows are flipped: the last row sits at box_lower.y. Within a slice each voxel
    centre takes the nearest pixel (the pixel cell containing it), clamped to the box. Along z a voxel
    layer takes the nearest slice, as a CT stack is read, or with ``interpolate`` the linear blend of the
    two slices whose centres bracket it. ``permute`` shuffles the pixels of every voxel layer with a
    permutation hashed from (seed, world lattice z index), as the paper piles up randomly permuted
    slices: each layer keeps the histogram of its slice, layers sharing one image are still permuted
    afresh, and a voxel's value does not depend on how the grid is cropped.
    """
    if not isinstance(grid, Grid):
        raise WeatheringError("image_stack needs a core.volume.grid.Grid to sample onto")
    seed = check_seed(seed)
    lower, upper = stack_box(grid, box_lower, box_upper)
    sampler = StackSampler(prepare_stack(images), lower, upper, grid.voxel_size, permute=bool(permute),
                           interpolate=bool(interpolate), seed=seed)
    out = np.empty(grid.shape, dtype=np.float32)
    step = max(1, 2_000_000 // (grid.shape[1] * grid.shape[2]))
    for s in range(0, grid.shape[0], step):
        e = min(grid.shape[0], s + step)
        out[s:e] = sampler.on_axes(*axes(grid, s, e))
    return out
