"""The mineral table: each mineral's interval of material values and its SE radius and spread (the paper's
Fig. 5 transfer functions), and which mineral a material value belongs to."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import WeatheringError, distinct


@dataclass(frozen=True)
class Mineral:
    """Material values m in [lower, upper) get SE radius W(m) = radius and perturbation width s(m) = spread
    (voxels). In a table, the topmost interval also takes its upper bound, so [0, 1] can be covered exactly."""

    name: str
    lower: float
    upper: float
    radius: float
    spread: float = 0.0

    def __post_init__(self):
        for label, v in (("lower", self.lower), ("upper", self.upper), ("radius", self.radius), ("spread", self.spread)):
            if not np.isfinite(v):
                raise WeatheringError(f"mineral {self.name!r}: {label} must be a finite number, got {v!r}")
        if not self.lower < self.upper:
            raise WeatheringError(
                f"mineral {self.name!r}: its interval [{self.lower:g}, {self.upper:g}) is empty; lower must be below upper")
        if self.radius < 0:
            raise WeatheringError(f"mineral {self.name!r}: radius must be ≥ 0 voxels, got {self.radius:g}")
        if self.spread < 0:
            raise WeatheringError(f"mineral {self.name!r}: spread must be ≥ 0 voxels, got {self.spread:g}")


class MineralTable:
    """Minerals sorted by interval, checked for overlaps, with vectorised lookup."""

    def __init__(self, minerals: Sequence[Mineral]):
        minerals = list(minerals)
        if not minerals:
            raise WeatheringError("the mineral table is empty; give at least one mineral")
        for m in minerals:
            if not isinstance(m, Mineral):
                raise WeatheringError(f"expected Mineral entries in the table, got {type(m).__name__}")
        self.order = np.argsort([m.lower for m in minerals], kind="stable")
        s = [minerals[i] for i in self.order]
        for a, b in zip(s, s[1:]):
            if b.lower < a.upper:
                b_lower, a_upper = distinct(b.lower, a.upper)
                raise WeatheringError(
                    f"minerals {a.name!r} [{a.lower:g}, {a_upper}) and {b.name!r} [{b_lower}, {b.upper:g}) overlap; "
                    "each material value must belong to one mineral")
        self.sorted = s
        self.lower = np.array([m.lower for m in s])
        self.upper = np.array([m.upper for m in s])
        self.radius = np.array([m.radius for m in s])
        self.spread = np.array([m.spread for m in s])
        self.contiguous = bool(np.all(self.lower[1:] == self.upper[:-1]))

    def positions(self, values: np.ndarray, nearest: bool = False) -> np.ndarray:
        """Index into the sorted table for each value, −1 where no interval covers it (with `nearest`,
        the interval nearest to it instead, the lower of two at equal distance)."""
        v = np.asarray(values)
        pos = np.searchsorted(self.lower, v, side="right") - 1
        safe = np.clip(pos, 0, None)
        top = len(self.lower) - 1
        ok = (pos >= 0) & ((v < self.upper[safe]) | ((safe == top) & (v == self.upper[top])))
        if not nearest:
            return np.where(ok, pos, -1)
        outside = np.flatnonzero(~ok)
        found = pos.copy().reshape(-1)
        if outside.size:
            w = v.reshape(-1)[outside, None]
            gap = np.maximum(self.lower - w, 0.0) + np.maximum(w - self.upper, 0.0)
            found[outside] = np.argmin(gap, axis=1)
        return found.reshape(pos.shape)

    def check_covers(self, material: np.ndarray) -> None:
        if material.size == 0:
            return
        if np.isnan(material).any():
            raise WeatheringError("the material volume contains NaN values; every voxel needs a material value")
        lo, hi = float(material.min()), float(material.max())
        if self.contiguous:
            if lo >= self.lower[0] and hi <= self.upper[-1]:
                return
            bad = material[(material < self.lower[0]) | (material > self.upper[-1])]
        else:
            bad = material[self.positions(material) < 0]
            if bad.size == 0:
                return
        raise WeatheringError(
            f"material values from {float(bad.min()):g} to {float(bad.max()):g} are covered by no mineral "
            f"(the minerals cover {self.describe()}); widen an interval or rescale the material")

    def reach(self):
        """The smallest and largest SE radius any mineral can draw: W(m) - s(m) (at least 0), W(m) + s(m)."""
        return max(0.0, float(np.min(self.radius - self.spread))), float(np.max(self.radius + self.spread))

    def describe(self) -> str:
        return ", ".join(f"{m.name} [{m.lower:g}, {m.upper:g})" for m in self.sorted)


def mineral_index(values, minerals: Sequence[Mineral], *, nearest: bool = False) -> np.ndarray:
    """Index into `minerals` (as given) of the mineral each material value belongs to; −1 if none, or
    with `nearest` the mineral whose interval is nearest (so every surface vertex gets a colour)."""
    table = MineralTable(minerals)
    pos = table.positions(values, nearest)
    return np.where(pos >= 0, table.order[np.clip(pos, 0, None)], -1)
