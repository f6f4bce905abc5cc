"""One progress line on stderr: rewritten in place on a terminal, one line per update otherwise."""

from __future__ import annotations

import sys


class ProgressLine:
    """Show progress messages on stderr unless disabled (``--quiet``); ``done()`` ends the line."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.tty = enabled and sys.stderr.isatty()
        self.dirty = False

    def show(self, msg: str) -> None:
        if self.tty:
            sys.stderr.write("\r\x1b[K" + msg)
            self.dirty = True
        else:
            sys.stderr.write(msg + "\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.dirty:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.dirty = False


def load_shown(path, constants, enabled: bool, **options):
    """``load_model`` with the builder's progress on a :class:`ProgressLine` (a large
    PRISM model takes seconds to build, before any solve starts)."""
    from surecost.grammar.loader import load_model

    line = ProgressLine(enabled)
    try:
        return load_model(path, constants, progress=line.show if enabled else None, **options)
    finally:
        line.done()
