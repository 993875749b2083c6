"""A direct numpy transcription of Eq. (3)-(10), independent of the generated code.

M(q) is assembled from body Jacobians written by hand (M = sum m J_v^T J_v + J_w^T I J_w);
C from Christoffel symbols of a central-difference dM/dq; G from the gradient of U (Eq. 10).
It is slow (hundreds of microseconds) and exists to cross-check ``UamModel`` in tests and as
the "straightforward" baseline in tools/bench.py.
"""

from __future__ import annotations

import numpy as np

from uam_offboard.model.params import UamParams
from uam_offboard.rotations import euler_rates_matrix_Q, rot_x, rot_y, rot_z

__all__ = ["mass_matrix_reference", "mcg_reference", "potential_reference"]

_EY = np.array([0.0, 1.0, 0.0])
_DOWN = np.array([0.0, 0.0, -1.0])


def _drx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[0, 0, 0], [0, -s, -c], [0, c, -s]], dtype=float)


def _dry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[-s, 0, c], [0, 0, 0], [-c, 0, -s]], dtype=float)


def _drz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[-s, -c, 0], [c, -s, 0], [0, 0, 0]], dtype=float)


def _links(P: UamParams, a1: float, a2: float):
    """(mass, inertia diag, r^b, dr^b/dphi1, dr^b/dphi2, R_link, joint columns) per link."""
    d = np.asarray(P.arm_mount_offset_m, dtype=float)
    R1, R12 = rot_y(a1), rot_y(a1 + a2)
    dR1, dR12 = _dry(a1), _dry(a1 + a2)
    l1, l2 = P.link1_length_m, P.link2_length_m
    r1 = d + R1 @ _DOWN * (l1 / 2)
    r2 = d + R1 @ _DOWN * l1 + R12 @ _DOWN * (l2 / 2)
    dr1 = (dR1 @ _DOWN * (l1 / 2), np.zeros(3))
    dr2 = (dR1 @ _DOWN * l1 + dR12 @ _DOWN * (l2 / 2), dR12 @ _DOWN * (l2 / 2))
    return (
        (P.link1_mass_kg, np.diag(P.link1_inertia_kg_m2), r1, dr1, R1, (1.0, 0.0)),
        (P.link2_mass_kg, np.diag(P.link2_inertia_kg_m2), r2, dr2, R12, (1.0, 1.0)),
    )


def mass_matrix_reference(P: UamParams, q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    ph, th, ps, a1, a2 = q[3:8]
    Rb = rot_z(ps) @ rot_y(th) @ rot_x(ph)
    dRb = (rot_z(ps) @ rot_y(th) @ _drx(ph), rot_z(ps) @ _dry(th) @ rot_x(ph),
           _drz(ps) @ rot_y(th) @ rot_x(ph))
    Q = euler_rates_matrix_Q(ph, th)
    M = np.zeros((8, 8))
    # body: Eq. (8)
    M[0:3, 0:3] += P.body_mass_kg * np.eye(3)
    M[3:6, 3:6] += Q.T @ np.diag(P.body_inertia_kg_m2) @ Q
    # links: Eq. (3), (4), (9)
    for m, I, r, dr, Ri, cols in _links(P, a1, a2):
        Jv = np.zeros((3, 8))
        Jv[:, 0:3] = np.eye(3)
        for k in range(3):
            Jv[:, 3 + k] = dRb[k] @ r
        Jv[:, 6] = Rb @ dr[0]
        Jv[:, 7] = Rb @ dr[1]
        Jw = np.zeros((3, 8))
        Jw[:, 3:6] = Q
        Jw[:, 6] = _EY * cols[0]
        Jw[:, 7] = _EY * cols[1]
        Jw = Ri.T @ Jw
        M += m * Jv.T @ Jv + Jw.T @ I @ Jw
    return M


def potential_reference(P: UamParams, q) -> float:
    q = np.asarray(q, dtype=float)
    Rb = rot_z(q[5]) @ rot_y(q[4]) @ rot_x(q[3])
    g = P.gravity_m_s2
    U = P.body_mass_kg * g * q[2]  # Eq. (10)
    for m, _I, r, _dr, _Ri, _c in _links(P, q[6], q[7]):
        U += m * g * (q[2] + (Rb @ r)[2])
    return float(U)


def mcg_reference(P: UamParams, q, qd, h: float = 1e-6):
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    M = mass_matrix_reference(P, q)
    dM = np.zeros((8, 8, 8))  # dM[i] = dM/dq_i
    G = np.zeros(8)
    for i in range(8):
        e = np.zeros(8)
        e[i] = h
        dM[i] = (mass_matrix_reference(P, q + e) - mass_matrix_reference(P, q - e)) / (2 * h)
        G[i] = (potential_reference(P, q + e) - potential_reference(P, q - e)) / (2 * h)
    C = np.zeros((8, 8))
    for k in range(8):
        for j in range(8):
            C[k, j] = 0.5 * sum((dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * qd[i]
                                for i in range(8))
    return M, C, G
