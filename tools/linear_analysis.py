#!/usr/bin/env python3
"""Linearised x-pitch analysis of the underactuated cascade (docs/control.md).

Hover, arm hanging (phi1 = phi2 = 0), small angles. From UamModel at that pose:
M11 = m_tot, M12 = M[x, theta] (the arm's first moment, negative: pitching up swings the arm
backwards), M22 = M[theta, theta]. Thrust T = m_tot g tilted by theta gives F_x = T theta.

Body-point plant (what Eq. 19 with M12 = 0 controls):
    M11 xddot + M12 thetaddot = T theta   ->  x / theta = (T - M12 s^2) / (M11 s^2),
zeros at s^2 = T / M12, i.e. s = +-j sqrt(T / |M12|) for M12 < 0: undamped zeros that the
closed-loop poles approach as the position gain grows.
COM plant (what the underactuated design controls): c = x + (M12 / M11) theta,
    M11 cddot = T theta  ->  c / theta = g / s^2, no zeros.

The script builds the closed loop of each design - position law (linear part of Eq. 17-18 or
SM/SMPID), the RBF as what it is near e = 0 (an integral of s with gain sum(h^2)/delta), the
desired pitch theta_d = (F_x / m) / g, the 2nd-order command filter, and the attitude law of
Eq. (24) acting on the attitude dynamics - and prints its eigenvalues.

    python tools/linear_analysis.py
"""

from __future__ import annotations

import math
import sys

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))

from uam_offboard.control.config import default_config  # noqa: E402
from uam_offboard.model import UamModel, UamParams  # noqa: E402


def rbf_gain(cfg) -> float:
    r = cfg.rbf_position
    h0 = [math.exp(-(ce * ce + cd * cd) / r.width ** 2) for ce, cd in zip(r.centers_e, r.centers_edot, strict=True)]
    return sum(v * v for v in h0) / r.delta


def closed_loop(cfg, *, body_point: bool, rbf: bool, params: UamParams):
    model = UamModel(params)
    M, _, _ = model.mcg(np.zeros(8), np.zeros(8))
    m, M12, g = M[0, 0], M[0, 4], params.gravity_m_s2
    a, lam = cfg.position.alpha[0], cfg.position.lam[0]
    aa, la = cfg.attitude.alpha[1], cfg.attitude.lam[1]
    wn, z = cfg.cmd_filter_wn_rad_s, cfg.cmd_filter_zeta
    ka = rbf_gain(cfg) if rbf else 0.0
    # states: [y, ydot, Fhat, xf, vf, th, thd], y = measured position (x or c), ref = 0
    # plant: c'' = g th; x = c - (M12/m) th -> x'' = g th - (M12/m) th''
    A = np.zeros((7, 7))

    def acc_cmd(row_y, row_yd):
        # e = -y, edot = -ydot: pddot_cmd = -(a + lam) ydot - a lam y (linear part of Eq. 18)
        v = np.zeros(7)
        v[row_y] = -a * lam
        v[row_yd] = -(a + lam)
        return v

    # theta_d = (acc_cmd - Fhat) / g
    th_d = acc_cmd(0, 1)
    th_d[2] -= 1.0
    th_d /= g
    # filter: xf' = vf, vf' = wn^2 (th_d - xf) - 2 z wn vf
    filt_acc = wn * wn * th_d
    filt_acc[3] -= wn * wn
    filt_acc[4] -= 2 * z * wn
    # attitude law (Eq. 24, linear part, ideal torque inverse): thdd = xf'' + (aa + la)(vf - thd) + aa la (xf - th)
    thdd = filt_acc.copy()
    thdd[4] += aa + la
    thdd[6] -= aa + la
    thdd[3] += aa * la
    thdd[5] -= aa * la
    A[0, 1] = 1.0
    A[3, 4] = 1.0
    A[4] = filt_acc
    A[5, 6] = 1.0
    A[6] = thdd
    if body_point:
        # y = x: x'' = g th - (M12/m) th''
        A[1] = -(M12 / m) * thdd
        A[1, 5] += g
    else:
        A[1, 5] = g
    # Fhat' = -ka s, s = edot + a e = -(ydot + a y)
    A[2, 0] = ka * a
    A[2, 1] = ka
    if not rbf:  # no estimator: drop the (then constant) Fhat state
        keep = [0, 1, 3, 4, 5, 6]
        A = A[np.ix_(keep, keep)]
    return np.linalg.eigvals(A), dict(m=m, M12=M12, zero=math.sqrt(m * g / abs(M12)))


def main() -> int:
    params = UamParams.paper()
    cases = [
        ("Table 2 gains, body point (Eq. 19 as printed)", default_config("ngftsm", "full"), True, False),
        ("Table 2 gains + RBF, body point", default_config("cngftsm", "full"), True, True),
        ("underactuated defaults, body point", default_config("ngftsm", "underactuated"), True, False),
        ("underactuated defaults, COM", default_config("ngftsm", "underactuated"), False, False),
        ("underactuated defaults + RBF, COM", default_config("cngftsm", "underactuated"), False, True),
    ]
    for title, cfg, bp, rbf in cases:
        eig, info = closed_loop(cfg, body_point=bp, rbf=rbf, params=params)
        worst = max(eig.real)
        print(f"{title}:")
        print(f"  M11 = {info['m']:.3f} kg, M12 = {info['M12']:.4f} kg m, tilt->x zeros at +-j{info['zero']:.1f} rad/s")
        print(f"  position poles -{cfg.position.lam[0]:g}, -{cfg.position.alpha[0]:g}; attitude poles "
              f"-{cfg.attitude.lam[1]:g}, -{cfg.attitude.alpha[1]:g}; filter {cfg.cmd_filter_wn_rad_s:g} rad/s"
              + (f"; RBF integral gain {rbf_gain(cfg):.0f} 1/s^2" if rbf else ""))
        print("  closed-loop eigenvalues: " + ", ".join(f"{e.real:.1f}{e.imag:+.1f}j" for e in sorted(eig, key=lambda e: e.real)))
        print(f"  max real part {worst:+.2f} -> {'STABLE' if worst < 0 else 'UNSTABLE'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
