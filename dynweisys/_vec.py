"""Small vector helpers for the per-sample hot path (the streaming weigher).

``numpy.cross`` handles general axes and broadcasting through ``moveaxis``; for the 3-vectors
and (n, 3) batches of this package the component formula is several times faster.
"""

from __future__ import annotations

import numpy as np


def cross(a, b) -> np.ndarray:
    """a × b for 3-vectors or (..., 3) arrays (broadcast like ``numpy.cross``).

    >>> cross([1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    array([0., 0., 1.])
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim == 1 and b.ndim == 1:
        a0, a1, a2 = a
        b0, b1, b2 = b
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out
