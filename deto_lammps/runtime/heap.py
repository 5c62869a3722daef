"""The C heap of this process: freed memory handed back to the system."""

from __future__ import annotations


def release_free_heap() -> None:
    """Hand the free pages of the C heap back to the system (glibc's ``malloc_trim(0)``): called
    before a factorisation, the largest allocation of a run. glibc keeps memory that numpy has
    freed (the setup's transients, the last iteration's arrays) resident, and the factors would
    then be allocated above it: a lower one-rank peak for a few ms a call (docs/performance.md).
    Does nothing where the C library has no malloc_trim."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


_TRIM: list = []


def _malloc_trim():
    if not _TRIM:
        import ctypes

        try:  # the C library this process already runs on
            _TRIM.append(ctypes.CDLL(None).malloc_trim)
        except (OSError, AttributeError):
            _TRIM.append(None)
    return _TRIM[0]
