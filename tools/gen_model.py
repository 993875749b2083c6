#!/usr/bin/env python3
"""Derive M(q), C(q, qdot), G(q) of the paper's Eq. (11) symbolically and write them as
numba-compiled straight-line code to ``uam_offboard/model/_generated.py``.

Why code generation: the Euler-Lagrange model of Eq. (5)-(10) is fixed in structure and only
its parameters change, so the symbolic derivation (Christoffel symbols included) is done once,
common subexpressions are shared, and the result is plain scalar arithmetic that numba compiles
to ~1 us per evaluation. The generated file is committed, so installing the package needs
neither sympy nor this script; tests re-derive nothing but check the physics independently
(``model/reference.py`` builds M from body Jacobians numerically).

Kernels written: ``mcg_into`` (M, C, G: the model's public form, ``UamModel.mcg``, the
controller's), ``mg_into`` (M and G), and for the plant's RK4 stage with a prescribed arm
``deriv6_into`` / ``deriv6_thrust_into`` (issue 13 item 5): the same elimination as
``mcg_into`` pruned to what a prescribed arm uses, everything in registers, the Cholesky
solve unrolled -- the operations of ``plant.deriv_reference`` in the same order, so the
plant's numbers do not move by a bit (tests/unit/test_physics_kernels.py).

Geometry (issue #2): planar 2-link arm, joint 1 at the body COM plus a body-frame mounting
offset d, both joint axes along body y; phi1 = phi2 = 0 hangs straight down (-z_b); link 1's
frame is the body frame rotated by Ry(phi1), link 2's by Ry(phi1 + phi2); each link's COM at
mid-length on its own -z axis; inertias diagonal in the link frames.

Run:  python tools/gen_model.py   (takes 10-30 s; needs sympy)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

OUT = Path(__file__).resolve().parents[1] / "uam_offboard" / "model" / "_generated.py"

# parameter vector layout (must match UamParams.as_vector)
PRM_NAMES = ["m_b", "Ixx", "Iyy", "Izz", "m1", "Ix1", "Iy1", "Iz1", "l1",
             "m2", "Ix2", "Iy2", "Iz2", "l2", "dx", "dy", "dz", "g"]


def Rx(a):
    return sp.Matrix([[1, 0, 0], [0, sp.cos(a), -sp.sin(a)], [0, sp.sin(a), sp.cos(a)]])


def Ry(a):
    return sp.Matrix([[sp.cos(a), 0, sp.sin(a)], [0, 1, 0], [-sp.sin(a), 0, sp.cos(a)]])


def Rz(a):
    return sp.Matrix([[sp.cos(a), -sp.sin(a), 0], [sp.sin(a), sp.cos(a), 0], [0, 0, 1]])


def derive():
    q = sp.symbols("q0:8", real=True)
    qd = sp.symbols("qd0:8", real=True)
    P = dict(zip(PRM_NAMES, sp.symbols(PRM_NAMES, real=True), strict=True))
    x, y, z, ph, th, ps, a1, a2 = q
    p = sp.Matrix([x, y, z])
    Rb = Rz(ps) * Ry(th) * Rx(ph)                            # Eq. (1): R_b, ZYX
    Q = sp.Matrix([[1, 0, -sp.sin(th)],                      # Eq. (2): omega_b = Q Phidot
                   [0, sp.cos(ph), sp.sin(ph) * sp.cos(th)],
                   [0, -sp.sin(ph), sp.cos(ph) * sp.cos(th)]])
    d = sp.Matrix([P["dx"], P["dy"], P["dz"]])
    down = sp.Matrix([0, 0, -1])
    R1, R2 = Ry(a1), Ry(a1 + a2)
    r1 = d + R1 * down * (P["l1"] / 2)                       # link COMs in the body frame
    r2 = d + R1 * down * P["l1"] + R2 * down * (P["l2"] / 2)
    ey = sp.Matrix([0, 1, 0])
    qv = sp.Matrix(q)

    def Jw_body(joint_cols):
        # angular velocity of a body in the body frame = Q Phidot + e_y * (joint rates)
        J = sp.zeros(3, 8)
        J[:, 3:6] = Q
        for c in joint_cols:
            J[:, 6 + c] = ey
        return J

    M = sp.zeros(8, 8)
    # quadrotor body, Eq. (8)
    Jv_b = sp.zeros(3, 8)
    Jv_b[:, 0:3] = sp.eye(3)
    Ib = sp.diag(P["Ixx"], P["Iyy"], P["Izz"])
    Jw_b = Jw_body([])
    M += P["m_b"] * Jv_b.T * Jv_b + Jw_b.T * Ib * Jw_b
    # links, Eq. (3), (4), (9)
    U = P["m_b"] * P["g"] * z                                 # Eq. (10)
    for m, (Ix, Iy, Iz), r, Ri, cols in (
        (P["m1"], (P["Ix1"], P["Iy1"], P["Iz1"]), r1, R1, [0]),
        (P["m2"], (P["Ix2"], P["Iy2"], P["Iz2"]), r2, R2, [0, 1]),
    ):
        pi = p + Rb * r
        Jv = pi.jacobian(qv)
        Jw = Ri.T * Jw_body(cols)                              # in the link frame
        M += m * Jv.T * Jv + Jw.T * sp.diag(Ix, Iy, Iz) * Jw
        U += m * P["g"] * pi[2]
    # no expansion: cse on the product form keeps the shared structure (R_b, Jacobians)
    G = sp.Matrix([sp.diff(U, qi) for qi in q])
    # Christoffel symbols of the first kind: C[k, j] = sum_i c_kij qd_i, so Mdot - 2C is skew
    dM = [M.diff(qi) for qi in q]
    C = sp.zeros(8, 8)
    for k in range(8):
        for j in range(8):
            acc = 0
            for i in range(8):
                acc += sp.Rational(1, 2) * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * qd[i]
            C[k, j] = acc
    return q, qd, P, M, C, G


def emit(q, qd, P, M, C, G) -> str:
    t0 = time.time()
    outs = []
    names = []
    for i in range(8):
        for j in range(i, 8):
            outs.append(M[i, j])
            names.append(("M", i, j))
    for i in range(8):
        for j in range(8):
            outs.append(C[i, j])
            names.append(("C", i, j))
    for i in range(8):
        outs.append(G[i])
        names.append(("G", i, None))
    repl, reduced = sp.cse(outs, symbols=sp.numbered_symbols("t"), optimizations="basic")
    print(f"cse: {len(repl)} temporaries in {time.time() - t0:.1f} s", file=sys.stderr)
    pr = PythonCodePrinter({"standard": "python3"})

    def code(e):
        return pr.doprint(e)

    lines = [
        '"""GENERATED by tools/gen_model.py -- do not edit by hand.',
        "",
        "M(q), C(q, qdot) (Christoffel symbols, Mdot - 2C skew) and G(q) of Eq. (11) for the",
        "8-DoF aerial manipulator, as straight-line numba code. Parameter vector layout:",
        f"{PRM_NAMES}",
        '"""',
        "# ruff: noqa",
        "import math",
        "from collections import namedtuple",
        "",
        "from numba import njit",
        "",
        "from uam_offboard import _numba_cache",
        "",
        "_numba_cache.install()  # caches keyed by every kernel source (no manual wipe)",
        "",
        f"PRM_NAMES = {PRM_NAMES!r}",
        "# named indices of the parameter vector: prm[PRM.g], numba-constant",
        'PRM = namedtuple("Prm", PRM_NAMES)(*range(len(PRM_NAMES)))',
        "",
        "",
        "@njit(cache=True, fastmath=False, nogil=True)",
        "def mcg_into(q, qd, prm, M, C, G):",
        '    """Fill M (8, 8), C (8, 8), G (8,) in place."""',
    ]
    for i, s in enumerate(q):
        lines.append(f"    {s} = q[{i}]")
    for i, s in enumerate(qd):
        lines.append(f"    {s} = qd[{i}]")
    for i, n in enumerate(PRM_NAMES):
        lines.append(f"    {n} = prm[{i}]")
    for s, e in repl:
        lines.append(f"    {s} = {code(e)}")
    for (kind, i, j), e in zip(names, reduced, strict=True):
        if kind == "M":
            lines.append(f"    M[{i}, {j}] = {code(e)}")
            if i != j:
                lines.append(f"    M[{j}, {i}] = M[{i}, {j}]")
        elif kind == "C":
            lines.append(f"    C[{i}, {j}] = {code(e)}")
        else:
            lines.append(f"    G[{i}] = {code(e)}")
    body = "\n".join(lines) + "\n"
    return body + emit_deriv6(q, qd, repl, reduced, names)


def _needed(repl, exprs):
    """The temporaries of ``repl`` (cse order) that ``exprs`` use, directly or through other
    temporaries: the rest is dead code for a kernel that writes only those outputs."""
    defs = dict(repl)
    need = set()
    todo = [s for e in exprs for s in sp.sympify(e).free_symbols if s in defs]
    while todo:
        s = todo.pop()
        if s in need:
            continue
        need.add(s)
        todo.extend(f for f in defs[s].free_symbols if f in defs and f not in need)
    return [(s, e) for s, e in repl if s in need]


def emit_deriv6(q, qd, repl, reduced, names) -> str:
    """The right-hand side of plant._deriv for a prescribed arm (fixed, swing, servo) as
    one function, from *the same* common-subexpression elimination as ``mcg_into`` (every
    number by the same operations in the same order, bit for bit), with every intermediate
    in a register: rows 0-5 of M as locals (never stored), rhs_i = tau_i - G_i -
    sum_j C_ij qd_j for i < 6 in the order of the loop it replaces (s = tau[i] - G[i],
    then s -= C[i, j] qd[j] for j = 0..7; C is never stored), the arm's coupling
    rhs_i -= M_i6 qa_0 + M_i7 qa_1, plant._chol_solve_ws's 6 x 6 Cholesky unrolled, and
    xdot. Rows 6-7 of C and G (the arm's own equations, which a prescribed arm does not
    use) are not computed. ``deriv6_thrust_into`` forms the underactuated generalised force
    of plant._gen_force inside, from the model's own sines and cosines."""
    out = dict(zip(names, reduced, strict=True))
    keep = [out[("M", i, j)] for i in range(6) for j in range(i, 8)]
    keep += [out[("C", i, j)] for i in range(6) for j in range(8)]
    keep += [out[("G", i, None)] for i in range(6)]
    pr = PythonCodePrinter({"standard": "python3"})
    src = ""
    for thrust in (False, True):
        name = "deriv6_thrust_into" if thrust else "deriv6_into"
        args = "x, prm, u, tau_ext, qa0, qa1, xdot" if thrust else "x, prm, tau, qa0, qa1, xdot"
        doc = ("tau = plant._gen_force(x, u, tau_ext, underactuated)" if thrust
               else "the generalised force tau (8,)")
        lines = ["", "", "@njit(cache=True, fastmath=False, nogil=True)", f"def {name}({args}):",
                 '    """xdot (16,) of Eq. (11) at x = [q, qd] (16,) with the arm prescribed',
                 f"    (joint accelerations qa0, qa1), {doc}:",
                 '    plant.deriv_reference\'s operations in order (see tools/gen_model.py)."""']
        body = _rhs6_body(q, qd, repl, keep, out, pr)
        lines += body[0]
        if thrust:
            lines += _thrust_lines(q, repl)
            lines += body[1](lambda i: f"tau{i}")
        else:
            lines += body[1](lambda i: f"tau[{i}]")
        for i in range(6):
            lines.append(f"    rhs_{i} = rhs_{i} - (M_{i}_6 * qa0 + M_{i}_7 * qa1)")

        def A(i, j):
            return f"M_{min(i, j)}_{max(i, j)}"
        n = 6
        for i in range(n):
            for j in range(i + 1):
                lines.append(f"    s = {A(i, j)}")
                for k in range(j):
                    lines.append(f"    s -= L{i}{k} * L{j}{k}")
                if i == j:
                    lines.append(f"    L{i}{i} = math.sqrt(s) if s > 0.0 else 1e-300")
                else:
                    lines.append(f"    L{i}{j} = s / L{j}{j}")
        for i in range(n):
            lines.append(f"    s = rhs_{i}")
            for k in range(i):
                lines.append(f"    s -= L{i}{k} * y{k}")
            lines.append(f"    y{i} = s / L{i}{i}")
        for i in range(n - 1, -1, -1):
            lines.append(f"    s = y{i}")
            for k in range(i + 1, n):
                lines.append(f"    s -= L{k}{i} * z{k}")
            lines.append(f"    z{i} = s / L{i}{i}")
        for i in range(8):
            lines.append(f"    xdot[{i}] = qd{i}")
        for i in range(6):
            lines.append(f"    xdot[{8 + i}] = z{i}")
        lines.append("    xdot[14] = qa0")
        lines.append("    xdot[15] = qa1")
        src += "\n".join(lines) + "\n"
    return src


def _thrust_lines(q, repl):
    """Lines defining tau0..tau5 of plant._gen_force (underactuated, plus tau_ext) from the
    model's own sine and cosine temporaries (math.cos(q3) is the same number wherever it is
    evaluated)."""
    trig = {}
    for s_, e in repl:
        for fn in (sp.sin, sp.cos):
            for a in (q[3], q[4], q[5]):
                if e == fn(a):
                    trig[(fn, a)] = str(s_)
    lines = []
    names = {}
    for fn, short in ((sp.cos, "c"), (sp.sin, "s")):
        for a, ang in ((q[3], "ph"), (q[4], "th"), (q[5], "ps")):
            nm = f"{short}{ang}_"
            lines.append(f"    {nm} = {trig.get((fn, a), f'math.{fn.__name__}({a})')}")
            names[(short, ang)] = nm
    cph, sph, cth, sth = names[("c", "ph")], names[("s", "ph")], names[("c", "th")], \
        names[("s", "th")]
    cps, sps = names[("c", "ps")], names[("s", "ps")]
    # plant._gen_force's expressions, operation for operation
    taus = [f"u[0] * ({cps} * {sth} * {cph} + {sps} * {sph})",
            f"u[0] * ({sps} * {sth} * {cph} - {cps} * {sph})",
            f"u[0] * ({cth} * {cph})",
            "u[1]",
            f"{cph} * u[2] - {sph} * u[3]",
            f"-{sth} * u[1] + {sph} * {cth} * u[2] + {cph} * {cth} * u[3]"]
    for i, t in enumerate(taus):
        lines.append(f"    tau{i} = ({t}) + tau_ext[{i}]")
    return lines


def _rhs6_body(q, qd, repl, keep, out, pr):
    """(the lines up to M's body rows as locals M_i_j, a function tau_name -> the lines of
    rhs_0..rhs_5)."""
    lines = []
    for i, s in enumerate(q):
        lines.append(f"    {s} = x[{i}]")
    for i, s in enumerate(qd):
        lines.append(f"    {s} = x[{8 + i}]")
    for i, n in enumerate(PRM_NAMES):
        lines.append(f"    {n} = prm[{i}]")
    for s, e in _needed(repl, keep):
        lines.append(f"    {s} = {pr.doprint(e)}")
    for i in range(6):
        for j in range(i, 8):
            lines.append(f"    M_{i}_{j} = {pr.doprint(out[('M', i, j)])}")

    def rhs(tau):
        r = []
        for i in range(6):
            r.append(f"    s = {tau(i)} - ({pr.doprint(out[('G', i, None)])})")
            for j in range(8):
                r.append(f"    s -= ({pr.doprint(out[('C', i, j)])}) * qd{j}")
            r.append(f"    rhs_{i} = s")
        return r
    return lines, rhs


def emit_mass_gravity(q, P, M, G) -> str:
    """A second kernel without C (for the plant: C qdot is formed from the same Christoffel
    code, but M and G alone are needed for impulses and static checks)."""
    outs = [M[i, j] for i in range(8) for j in range(i, 8)] + [G[i] for i in range(8)]
    repl, reduced = sp.cse(outs, symbols=sp.numbered_symbols("u"), optimizations="basic")
    pr = PythonCodePrinter({"standard": "python3"})
    lines = ["", "", "@njit(cache=True, nogil=True)", "def mg_into(q, prm, M, G):",
             '    """Fill M (8, 8) and G (8,) in place."""']
    for i, s in enumerate(q):
        lines.append(f"    {s} = q[{i}]")
    for i, n in enumerate(PRM_NAMES):
        lines.append(f"    {n} = prm[{i}]")
    for s, e in repl:
        lines.append(f"    {s} = {pr.doprint(e)}")
    k = 0
    for i in range(8):
        for j in range(i, 8):
            lines.append(f"    M[{i}, {j}] = {pr.doprint(reduced[k])}")
            if i != j:
                lines.append(f"    M[{j}, {i}] = M[{i}, {j}]")
            k += 1
    for i in range(8):
        lines.append(f"    G[{i}] = {pr.doprint(reduced[k])}")
        k += 1
    return "\n".join(lines) + "\n"


def main() -> int:
    t0 = time.time()
    q, qd, P, M, C, G = derive()
    print(f"derived in {time.time() - t0:.1f} s", file=sys.stderr)
    src = emit(q, qd, P, M, C, G) + emit_mass_gravity(q, P, M, G)
    OUT.write_text(src)
    # no cache wipe: uam_offboard/_numba_cache.py keys every kernel's cache by a hash of all
    # kernel sources, this file included
    print(f"wrote {OUT} ({len(src.splitlines())} lines) in {time.time() - t0:.1f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
