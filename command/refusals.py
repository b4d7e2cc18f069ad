"""The file command's exit codes and its one-line refusal (``Failure``), shared by every step of it."""
from __future__ import annotations

EXIT_OK, EXIT_USAGE, EXIT_READ, EXIT_WEATHER, EXIT_WRITE = 0, 2, 3, 4, 5


class Failure(Exception):
    """A refusal of the file command: an exit code and one line."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


def first_line(exc) -> str:
    """The first line of an exception's text, without Blender's "Error: " prefixes: what a refusal quotes."""
    text = str(exc).strip()
    for prefix in ("Error: ", "RuntimeError: "):
        text = text.replace(prefix, "")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__
