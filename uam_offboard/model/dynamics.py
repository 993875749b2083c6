"""The 8-DoF aerial-manipulator model of Eq. (1)-(13): ``UamModel(params).mcg(q, qd)``.

q = [x, y, z, phi, theta, psi, phi1, phi2]: body COM position in the z-up world (NWU),
ZYX Euler angles (R_b = Rz(psi) Ry(theta) Rx(phi)), arm joint angles. M, C, G of Eq. (11)
come from the symbolic Euler-Lagrange derivation in tools/gen_model.py (C from Christoffel
symbols, so Mdot - 2C is skew-symmetric), compiled with numba.

Also here: the system centre of mass c(q) and its velocity, which the underactuated
position loop controls (docs/control.md explains why).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from uam_offboard import _numba_cache
from uam_offboard.model._generated import PRM, mcg_into, mg_into
from uam_offboard.model.params import UamParams

_numba_cache.install()  # caches keyed by every kernel source (no manual wipe)

__all__ = ["UamModel", "NQ", "mcg_kernel", "com_kernel"]

NQ = 8


@njit(cache=True, nogil=True)
def mcg_kernel(q, qd, prm):
    M = np.empty((8, 8))
    C = np.empty((8, 8))
    G = np.empty(8)
    mcg_into(q, qd, prm, M, C, G)
    return M, C, G


@njit(cache=True, nogil=True, parallel=False)
def _mcg_batch(Q, QD, prm, M, C, G):
    for n in prange(Q.shape[0]):
        mcg_into(Q[n], QD[n], prm, M[n], C[n], G[n])


@njit(cache=True, nogil=True)
def com_kernel(q, qd, prm, out):
    """System COM position c (out[0:3]) and velocity cdot (out[3:6]), z-up world, and the
    body-frame first-moment offset r_b = (sum m_i r_i^b) / m_tot (out[6:9])."""
    m_b, m1, l1, m2, l2 = prm[PRM.m_b], prm[PRM.m1], prm[PRM.l1], prm[PRM.m2], prm[PRM.l2]
    dx, dy, dz = prm[PRM.dx], prm[PRM.dy], prm[PRM.dz]
    mt = m_b + m1 + m2
    ph, th, ps, a1, a2 = q[3], q[4], q[5], q[6], q[7]
    s1, c1 = math.sin(a1), math.cos(a1)
    s12, c12 = math.sin(a1 + a2), math.cos(a1 + a2)
    # link COMs in the body frame: d + Ry(a1)(0,0,-l1/2), d + Ry(a1)(0,0,-l1) + Ry(a12)(0,0,-l2/2)
    k1 = 0.5 * m1 * l1 + m2 * l1
    k2 = 0.5 * m2 * l2
    rx = ((m1 + m2) * dx - k1 * s1 - k2 * s12) / mt
    ry = ((m1 + m2) * dy) / mt
    rz = ((m1 + m2) * dz - k1 * c1 - k2 * c12) / mt
    # d r_b / dt from the joint rates
    a1d, a12d = qd[6], qd[6] + qd[7]
    rxd = (-k1 * c1 * a1d - k2 * c12 * a12d) / mt
    rzd = (k1 * s1 * a1d + k2 * s12 * a12d) / mt
    cph, sph = math.cos(ph), math.sin(ph)
    cth, sth = math.cos(th), math.sin(th)
    cps, sps = math.cos(ps), math.sin(ps)
    R00 = cps * cth
    R01 = cps * sth * sph - sps * cph
    R02 = cps * sth * cph + sps * sph
    R10 = sps * cth
    R11 = sps * sth * sph + cps * cph
    R12 = sps * sth * cph - cps * sph
    R20 = -sth
    R21 = cth * sph
    R22 = cth * cph
    wx = R00 * rx + R01 * ry + R02 * rz
    wy = R10 * rx + R11 * ry + R12 * rz
    wz = R20 * rx + R21 * ry + R22 * rz
    out[0] = q[0] + wx
    out[1] = q[1] + wy
    out[2] = q[2] + wz
    # omega_b = Q(Phi) Phidot (Eq. 2); world rate omega = R omega_b
    phd, thd, psd = qd[3], qd[4], qd[5]
    obx = phd - sth * psd
    oby = cph * thd + sph * cth * psd
    obz = -sph * thd + cph * cth * psd
    # body-frame velocity of the offset point: omega_b x r_b + rdot_b
    vx = oby * rz - obz * ry + rxd
    vy = obz * rx - obx * rz
    vz = obx * ry - oby * rx + rzd
    out[3] = qd[0] + R00 * vx + R01 * vy + R02 * vz
    out[4] = qd[1] + R10 * vx + R11 * vy + R12 * vz
    out[5] = qd[2] + R20 * vx + R21 * vy + R22 * vz
    out[6] = rx
    out[7] = ry
    out[8] = rz


class UamModel:
    """M(q), C(q, qdot), G(q) of Eq. (11) for given :class:`UamParams`.

    >>> M, C, G = UamModel(UamParams.paper()).mcg(np.zeros(8), np.zeros(8))
    >>> M.shape, C.shape, G.shape
    ((8, 8), (8, 8), (8,))
    """

    def __init__(self, params: UamParams | None = None):
        self.params = params or UamParams.paper()
        self.prm = self.params.as_vector()

    def mcg(self, q, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M (8, 8), C (8, 8), G (8,)) at one state."""
        if type(q) is not np.ndarray or q.dtype != np.float64:
            q = np.asarray(q, dtype=np.float64)
        if type(qd) is not np.ndarray or qd.dtype != np.float64:
            qd = np.asarray(qd, dtype=np.float64)
        if q.shape != (NQ,) or qd.shape != (NQ,):
            raise ValueError(f"expected q and qd of shape (8,), got {q.shape} and {qd.shape}")
        M = np.empty((8, 8))
        C = np.empty((8, 8))
        G = np.empty(8)
        mcg_into(q, qd, self.prm, M, C, G)
        return M, C, G

    def mcg_batch(self, Q, QD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched form: Q, QD of shape (N, 8) -> M (N, 8, 8), C (N, 8, 8), G (N, 8)."""
        Q = np.ascontiguousarray(Q, dtype=np.float64)
        QD = np.ascontiguousarray(QD, dtype=np.float64)
        if Q.ndim != 2 or Q.shape[1] != NQ or Q.shape != QD.shape:
            raise ValueError(f"expected q and qd of shape (N, 8), got {Q.shape} and {QD.shape}")
        n = Q.shape[0]
        M = np.empty((n, 8, 8))
        C = np.empty((n, 8, 8))
        G = np.empty((n, 8))
        _mcg_batch(Q, QD, self.prm, M, C, G)
        return M, C, G

    def mass_gravity(self, q) -> tuple[np.ndarray, np.ndarray]:
        M = np.empty((8, 8))
        G = np.empty(8)
        mg_into(np.asarray(q, dtype=np.float64), self.prm, M, G)
        return M, G

    def energy(self, q, qd) -> tuple[float, float]:
        """(kinetic, potential) energy in J; potential zero at z = 0 for every body."""
        q = np.asarray(q, dtype=np.float64)
        qd = np.asarray(qd, dtype=np.float64)
        M, _ = self.mass_gravity(q)
        K = 0.5 * qd @ M @ qd
        c = self.com(q, qd)[0]
        U = self.params.total_mass_kg * self.params.gravity_m_s2 * c[2]
        return float(K), float(U)

    def com(self, q, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(c, cdot, r_b): system COM and its velocity (z-up world), body-frame offset."""
        out = np.empty(9)
        com_kernel(np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64),
                   self.prm, out)
        return out[0:3].copy(), out[3:6].copy(), out[6:9].copy()
