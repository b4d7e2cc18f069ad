"""How much memory a job may use, so a job that would not fit is refused before anything is allocated."""
from __future__ import annotations

import math
import os
import sys

# Tests (and cautious users) can pin the limit without building a grid that really is too big.
LIMIT_ENV = "STONE_WEATHERING_MEMORY_LIMIT"
MIB = 1024 * 1024


def available_bytes() -> int | None:
    """Memory the system could give us now, or None when the platform does not say."""
    if sys.platform == "win32":
        return _windows_available()
    try:
        # MemAvailable counts reclaimable cache; the sysconf free-page count would refuse far too early.
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        page = os.sysconf("SC_PAGE_SIZE")
        for name in ("SC_AVPHYS_PAGES", "SC_PHYS_PAGES"):  # macOS only has the total
            if name in os.sysconf_names:
                pages = os.sysconf(name)
                if pages > 0:
                    return int(pages) * int(page)
    except (OSError, ValueError):
        pass
    return None


def default_budget() -> int:
    """Bytes a job may use when the caller gives no budget: the memory available now, 8 GiB where the
    platform does not say."""
    available = available_bytes()
    return 8 * 2**30 if available is None else int(available)


def _windows_available() -> int | None:
    import ctypes

    class MEMORYSTATUSEX(ctypes.Structure):
        _fields_ = [
            ("dwLength", ctypes.c_ulong),
            ("dwMemoryLoad", ctypes.c_ulong),
            ("ullTotalPhys", ctypes.c_ulonglong),
            ("ullAvailPhys", ctypes.c_ulonglong),
            ("ullTotalPageFile", ctypes.c_ulonglong),
            ("ullAvailPageFile", ctypes.c_ulonglong),
            ("ullTotalVirtual", ctypes.c_ulonglong),
            ("ullAvailVirtual", ctypes.c_ulonglong),
            ("sullAvailExtendedVirtual", ctypes.c_ulonglong),
        ]

    status = MEMORYSTATUSEX()
    status.dwLength = ctypes.sizeof(MEMORYSTATUSEX)
    if not ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(status)):
        return None
    return int(status.ullAvailPhys)


# What set a job's budget (memory_limit's three sources), for a refusal to name.
FROM_VARIABLE, FROM_PREFERENCE, FROM_AVAILABLE = "variable", "preference", "available"


def memory_limit(preference_mib: float = 0.0, available: int | None = ...) -> int | None:
    """The byte budget for one job, or None for no limit.

    The environment variable wins outright (it may knowingly allow swapping); the preference can only
    lower the budget below what is available, never promise memory the machine does not have.
    """
    return _budget(preference_mib, available)[0]


def limit_source(preference_mib: float = 0.0, available: int | None = ...) -> str | None:
    """What set ``memory_limit``'s budget with the same arguments: FROM_VARIABLE, FROM_PREFERENCE (it is
    below what is available) or FROM_AVAILABLE; None when there is no limit but an infinite variable's or
    an unknown amount."""
    return _budget(preference_mib, available)[1]


def _budget(preference_mib: float, available) -> tuple[int | None, str | None]:
    override = os.environ.get(LIMIT_ENV, "").strip()
    if override:
        try:
            value = float(override)
        except ValueError:
            value = math.nan
        if value == math.inf:
            return None, None  # "as much as you like": no job is refused for its size
        if math.isfinite(value):
            return int(value), FROM_VARIABLE
    if available is ...:
        available = available_bytes()
    if 0 < preference_mib < math.inf:  # an infinite preference caps nothing below what is available
        preferred = int(preference_mib * MIB)
        if available is None or preferred <= available:
            return preferred, FROM_PREFERENCE
    return available, None if available is None else FROM_AVAILABLE


def over_budget(needed: int, limit: int, source: str | None, detail: str = "") -> str:
    """The words of a refusal for a job of `needed` bytes over the budget `limit` that `source` set (as
    ``limit_source`` says), naming that source and what to change; detail follows the figure (the grid)."""
    if source == FROM_VARIABLE:
        budget, fix = f"the {LIMIT_ENV} variable allows only {format_bytes(limit)}", f"or raise {LIMIT_ENV}"
    elif source == FROM_PREFERENCE:
        budget = f"the add-on's Memory Limit preference allows only {format_bytes(limit)}"
        fix = "or raise Memory Limit (Preferences ▸ Add-ons ▸ Stone Weathering)"
    else:
        budget, fix = f"only {format_bytes(limit)} is available now", "or close other programs"
    return f"would need about {format_bytes(needed)}{detail} but {budget}; lower the resolution, {fix}"


def format_bytes(n: int) -> str:
    for unit, size in (("GiB", 1024 ** 3), ("MiB", MIB), ("KiB", 1024)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} B"


def format_seconds(s: float) -> str:
    if s < 1:
        return "< 1 s"
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"
