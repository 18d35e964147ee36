"""Per-frame arrays from memory the process keeps instead of from fresh pages.

glibc serves an allocation above its mmap threshold (128 kB at first, raised only as far as
the largest block freed so far) from a mapping of its own and unmaps it when freed, and it
returns free memory at the top of its heap to the system beyond its trim threshold (128 kB
too): either way each frame's images, depth maps and fields fault their pages in again.
On this project's 2-core VM that was half of the cost of interpolating a 640 x 512 field
(docs/RESULTS.md, "Keeps up"). Raising both thresholds keeps such blocks for reuse.
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
# glibc's largest mmap threshold on 64-bit systems; above any per-frame array (a 1280 x 1024
# 32FC2 field is 10.5 MB)
MMAP_THRESHOLD_BYTES = 32 * 2**20
# free memory at the heap's top kept for reuse, at most
TRIM_THRESHOLD_BYTES = 64 * 2**20


def keep_freed_memory() -> bool:
    """Raise this process's glibc mmap and trim thresholds; False where the C library has no
    such settings (not glibc), which leaves its allocator as it is."""
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library('c')).mallopt
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) & bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    )
