"""The one error type for bad user input; the CLI prints it and exits 2."""

from __future__ import annotations


class MissionError(Exception):
    """Bad input at a place in a file, printed as `FILE:LINE:COL: error: message`.

    line and col are 1-based; either may be None when the input has no position (a missing
    file, a bad command-line argument).
    """

    def __init__(
        self, message: str, path: str | None = None, line: int | None = None, col: int | None = None
    ) -> None:
        super().__init__(message)
        self.message = message
        self.path = path
        self.line = line
        self.col = col

    def __str__(self) -> str:
        where = [str(part) for part in (self.path, self.line, self.col) if part is not None]
        prefix = ":".join(where) + ": " if where else ""
        return f"{prefix}error: {self.message}"
