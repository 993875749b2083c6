"""The paper's external disturbances, Eq. (39)-(40), as generalised forces (z-up frame).

The printed rows are garbled (signs run into neighbouring entries); each is read as a
three-vector, with the sign printed before a term belonging to that term:

    tau_p_ext   = [5, 5, 5]                          t in [0, 10]
                  [5 sin t, -5 cos t, 5 cos t]       t in (10, 20]
                  [-5 cos t, 5 sin t, -5 sin t]      t in (20, 30]
    tau_Phi_ext = [0.5 sin t, 0.5 cos t, -0.5 sin t]   t in [0, 10]
                  [-0.5 cos t, 0.5 sin t, 0.5 cos t]   t in (10, 20]
                  [0.5 sin t, -0.5 cos t, 0.5 sin t]   t in (20, 30]

and zero outside [0, 30] s. Units: N on p, N m on the Euler coordinates.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from uam_offboard import _numba_cache

_numba_cache.install()  # caches keyed by every kernel source (no manual wipe)

__all__ = ["paper_disturbance", "paper_disturbance_into"]


@njit(cache=True, nogil=True)
def paper_disturbance_into(t, out):
    """Fill out[0:8] with the Eq. (39)-(40) generalised disturbance at time t (s)."""
    for i in range(8):
        out[i] = 0.0
    if t < 0.0 or t > 30.0:
        return
    s, c = math.sin(t), math.cos(t)
    if t <= 10.0:
        out[0], out[1], out[2] = 5.0, 5.0, 5.0
        out[3], out[4], out[5] = 0.5 * s, 0.5 * c, -0.5 * s
    elif t <= 20.0:
        out[0], out[1], out[2] = 5.0 * s, -5.0 * c, 5.0 * c
        out[3], out[4], out[5] = -0.5 * c, 0.5 * s, 0.5 * c
    else:
        out[0], out[1], out[2] = -5.0 * c, 5.0 * s, -5.0 * s
        out[3], out[4], out[5] = 0.5 * s, -0.5 * c, 0.5 * s


def paper_disturbance(t_s: float) -> np.ndarray:
    """Eq. (39)-(40) at t: generalised force (8,) (entries 6, 7 on the arm are zero)."""
    out = np.zeros(8)
    paper_disturbance_into(float(t_s), out)
    return out
