"""Input errors that name the file and the place (line / frame / key) where the problem is."""

from __future__ import annotations

import os


class FormatError(ValueError):
    """A file that cannot be read as the format it claims; ``where`` is e.g. 'line 12', 'frame 40', "key 'fps'"."""

    def __init__(self, path: str | os.PathLike[str], where: str, reason: str) -> None:
        self.path = str(path)
        self.where = where
        self.reason = reason
        super().__init__(f"{self.path}: {where}: {reason}" if where else f"{self.path}: {reason}")

    def as_record(self) -> dict[str, str]:
        return {"file": self.path, "where": self.where, "reason": self.reason}
