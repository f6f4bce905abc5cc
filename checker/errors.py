"""The exception of a failed obligation (kept apart so that reading it imports nothing).

``checker/bounds.py`` declares its own ``Failed`` with the same meaning; the driver in
``check.py`` catches both, and imports ``bounds.py`` (and numpy) only for certificates
with ``subsolution`` or ``fsc`` evidence.
"""


class Failed(Exception):
    """An obligation does not hold (the message says why)."""
