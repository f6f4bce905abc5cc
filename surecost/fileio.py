"""Writing output files so that an interrupted run never leaves a half-written one."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_atomically(path, *texts: str) -> None:
    """Write the concatenation of ``texts`` to ``path``: a temporary file in the same
    folder, then a rename (``os.replace``). The file gets the usual permissions (0666
    less the umask; ``mkstemp`` alone would leave it 0600). The texts are written one
    after the other, so a large certificate is not copied into one more string."""
    from surecost.grammar.errors import ModelError

    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as e:  # a user's path, not a bug: exit 2 with a message, no traceback
        raise ModelError(f"cannot write the file ({e.strerror})", str(path)) from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            for text in texts:
                f.write(text)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):  # disk full, a directory in the way: the user's to fix
            raise ModelError(f"cannot write the file ({e.strerror})", str(path)) from None
        raise
