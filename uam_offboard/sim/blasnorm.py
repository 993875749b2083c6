"""The norm of a quaternion exactly as numpy computes it on this machine, compiled.

``np.linalg.norm(q)`` of a float64 4-vector is ``sqrt(q.dot(q))``, and ``q.dot(q)`` is the
BLAS ``ddot`` numpy is linked with. OpenBLAS's x86-64 kernels handle a vector this short in
their scalar tail loop, one fused multiply-add per element in order::

    fma(z, z, fma(y, y, fma(x, x, w * w)))

(``w * w`` is ``fma(w, w, 0.0)``: the same number). :func:`quat_norm` computes that with
LLVM's ``llvm.fma.f64`` from four floats, without building an array: the commander's
SET_ATTITUDE_TARGET check and the vehicle's attitude command (``sim/setpoints.py``,
``SimVehicle.command_attitude_unchecked``) take a tenth of a numpy call for it.

Another BLAS (or another kernel of it, another CPU) may sum differently. So at import the
compiled norm is compared with numpy's on a fixed sample of 4,096 vectors (unit, nearly
unit, random, tiny and huge scales); :data:`EXACT` says whether all of them agreed to the
last bit, and callers use numpy's dot when it is False.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["EXACT", "quat_norm", "unit_quaternion", "agrees_with_numpy"]


@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c rounded once (the CPU's fused multiply-add)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@njit("float64(float64, float64, float64, float64)", cache=True, nogil=True,
      error_model="numpy")
def quat_norm(w: float, x: float, y: float, z: float) -> float:
    """|q| as ``sqrt(np.array([w, x, y, z]).dot(...))`` computes it where :data:`EXACT`."""
    return math.sqrt(_fma(z, z, _fma(y, y, _fma(x, x, w * w))))


@njit("UniTuple(float64, 5)(float64, float64, float64, float64)", cache=True, nogil=True,
      error_model="numpy")
def unit_quaternion(w: float, x: float, y: float, z: float):
    """(|q|, w/|q|, x/|q|, y/|q|, z/|q|): the norm of :func:`quat_norm` and the four IEEE
    quotients (a zero or non-finite norm gives inf/NaN quotients, no exception)."""
    n = math.sqrt(_fma(z, z, _fma(y, y, _fma(x, x, w * w))))
    return n, w / n, x / n, y / n, z / n


def _sample() -> np.ndarray:
    rng = np.random.default_rng(20261216)
    unit = rng.standard_normal((1024, 4))
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    return np.vstack([unit, unit * (1.0 + rng.standard_normal((1024, 1)) * 1e-9),
                      rng.standard_normal((1024, 4)),
                      rng.standard_normal((1024, 4)) * np.exp(rng.uniform(-300, 300,
                                                                           (1024, 1)))])


def agrees_with_numpy(qs) -> bool:
    """True when :func:`quat_norm` equals ``sqrt(q.dot(q))`` to the last bit for every row."""
    with np.errstate(all="ignore"):            # overflowing squares: inf on both sides
        for q in np.asarray(qs, dtype=np.float64):
            w, x, y, z = q.tolist()
            a, b = quat_norm(w, x, y, z), math.sqrt(float(q.dot(q)))
            if not (a == b or (math.isnan(a) and math.isnan(b))):
                return False
    return True


#: the compiled norm is numpy's on this machine (checked at import on :func:`_sample`)
EXACT: bool = agrees_with_numpy(_sample())
