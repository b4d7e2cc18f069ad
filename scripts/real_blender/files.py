"""The files the checks make and read: the sphere STL, the extension zip, PLY and PNG headers, the panel's tab."""
from __future__ import annotations

import re
import struct
import subprocess
from pathlib import Path

from .chroot import CHECKOUT, log


def write_sphere_stl(path: Path, segments: int = 48, rings: int = 24, radius: float = 1.0) -> int:
    """A UV sphere as binary STL, made here so the check needs nothing but Blender in the root."""
    import math

    def point(i: int, j: int) -> tuple[float, float, float]:
        theta, phi = math.pi * i / rings, 2 * math.pi * j / segments
        return (radius * math.sin(theta) * math.cos(phi), radius * math.sin(theta) * math.sin(phi),
                radius * math.cos(theta))

    triangles = []
    for i in range(rings):
        for j in range(segments):
            a, b, c, d = point(i, j), point(i + 1, j), point(i + 1, j + 1), point(i, j + 1)
            if i > 0:
                triangles.append((a, b, d))
            if i < rings - 1:
                triangles.append((b, c, d))
    with open(path, "wb") as f:
        f.write(b"stone weathering real_blender sphere".ljust(80, b" "))
        f.write(struct.pack("<I", len(triangles)))
        for tri in triangles:
            f.write(struct.pack("<3f", 0.0, 0.0, 0.0))
            for v in tri:
                f.write(struct.pack("<3f", *v))
            f.write(b"\0\0")
    return len(triangles)


def ply_faces(path: Path) -> int:
    """Face count from a PLY header (ascii or binary: the header is text either way)."""
    with open(path, "rb") as f:
        head = f.read(4096)
    m = re.search(rb"element face (\d+)", head.split(b"end_header")[0])
    return int(m.group(1)) if m else 0


def build_zip(dest: Path) -> Path:
    pythons = [CHECKOUT / ".venv-bpy53" / "bin" / "python", CHECKOUT / ".venv-bpy50" / "bin" / "python"]
    python = next((p for p in pythons if p.exists()), None)
    if python is None:
        raise RuntimeError("no .venv-bpy53 (or .venv-bpy50) to build the zip with; run "
                           "`python3.11 scripts/dev.py test` once, or pass --zip")
    log(f"building the extension zip with {python.relative_to(CHECKOUT)}")
    out = subprocess.run([str(python), str(CHECKOUT / "scripts" / "build_extension.py"), "--output-dir",
                          str(dest)], capture_output=True, text=True, cwd=CHECKOUT)
    zips = sorted(dest.glob("*linux_x64.zip")) + sorted(dest.glob("*linux-x64.zip"))
    if out.returncode != 0 or not zips:
        raise RuntimeError("build_extension.py failed:\n" + (out.stdout + out.stderr)[-3000:])
    return zips[0]


def panel_category() -> str:
    m = re.search(r'bl_category\s*=\s*["\']([^"\']+)', (CHECKOUT / "ui" / "panel.py").read_text(encoding="utf-8"))
    return m.group(1) if m else "Weathering"


def png_header(path: Path) -> tuple[int, int, int]:
    """(width, height, bit depth) from a PNG's IHDR."""
    head = path.read_bytes()[:26]
    width, height = struct.unpack(">II", head[16:24])
    return width, height, head[24]
