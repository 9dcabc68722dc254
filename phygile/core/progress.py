"""Progress for long stages: a tqdm bar on a terminal, periodic plain lines in logs and CI.

tqdm alone redraws one line with carriage returns, which a CI log shows as one huge line (or not at all until
the stage ends). :func:`progress` returns a tqdm bar when stderr is a terminal and otherwise a bar that writes
one complete line every ``every_s`` seconds (and a last one when it closes), with the same postfix figures
(loss, reward, episode length, MPJPE …).

``PHYGILE_PROGRESS=plain|tty|off`` overrides the detection (tests, or a terminal that wants log lines).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import Any

from tqdm import tqdm


class PlainLines(tqdm):
    """A tqdm that prints whole lines (no carriage returns): for log files and CI."""

    def display(self, msg: str | None = None, pos: int | None = None) -> bool:
        line = self.__str__() if msg is None else msg
        if line:
            self.fp.write(line.strip() + "\n")
            self.fp.flush()
        return True


def progress_mode() -> str:
    """``tty``, ``plain`` or ``off``: ``$PHYGILE_PROGRESS`` if set, else ``tty`` when stderr is a terminal."""
    mode = os.environ.get("PHYGILE_PROGRESS", "").strip().lower()
    if mode in ("tty", "plain", "off"):
        return mode
    return "tty" if sys.stderr.isatty() else "plain"


def progress(iterable: Iterable[Any] | None = None, *, desc: str, total: int | None = None, initial: int = 0,
             unit: str = "it", disable: bool = False, every_s: float = 30.0) -> tqdm:
    """A progress bar for ``iterable`` (or ``total`` manual updates): tqdm on a TTY, a line every ``every_s``
    seconds otherwise. Use ``bar.set_postfix(...)`` for the live figures."""
    mode = progress_mode()
    if mode == "tty":
        return tqdm(iterable, desc=desc, total=total, initial=initial, unit=unit, disable=disable,
                    file=sys.stderr, dynamic_ncols=True)
    # tqdm only refreshes on update() once mininterval has passed: that is the line cadence
    return PlainLines(iterable, desc=desc, total=total, initial=initial, unit=unit,
                      disable=disable or mode == "off", file=sys.stderr, mininterval=every_s, maxinterval=every_s,
                      ncols=120, ascii=True)
