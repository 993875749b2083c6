"""CSV rows formatted by compiled code, byte for byte as Python's ``repr`` formats them.

The flight log's CSV writes every float in Python's shortest round-trip form (``repr``:
``csvlog.py``). Formatted by Python's ``%`` operator that is ~27 us a 142-column row on the
disk thread: at 250 Hz ~0.7 % of a core, half the log's cost (docs/flying.md, "Round 6").
:func:`format_rows` does the same in one compiled call for a block of rows, without the
GIL (the control loop never waits behind it).

The digits are Ryu's (Ulf Adams, "Ryu: fast float-to-string conversion", PLDI 2018): the
shortest decimal that reads back as the same double, and of several such the nearest -
what CPython's ``repr`` asks of David Gay's ``dtoa`` (mode 0). Written here from the
paper's algorithm (no code taken): 128-bit products from 64-bit halves, the tables of
powers of 5 computed at import with Python integers. The layout is CPython's
``format_float_short`` for ``repr``: fixed notation for decimal exponents -4 < decpt <= 16
(``0.0001``, ``1e+16``), ``.0`` after an integral value, at least two exponent digits
(``1e-05``), ``nan`` without a sign, ``inf``/``-inf``, ``-0.0``. Integer columns are
``int(x)`` (toward zero). Tested against ``repr`` on random bit patterns of every
exponent, the notation boundaries and the special values (tests/unit/test_records_floatfmt.py).
"""

from __future__ import annotations

import os

import numpy as np
from numba import njit, types

from uam_offboard import _numba_cache

__all__ = ["format_rows", "format_rows_py", "MAX_FIELD_BYTES"]

_numba_cache.install()

MAX_FIELD_BYTES = 25        # "-2.2250738585072014e-308" is 24, an int64 with its sign 20
_POW5_INV_BITCOUNT = 125
_POW5_BITCOUNT = 125
_M64 = (1 << 64) - 1


def _tables() -> tuple[np.ndarray, np.ndarray]:
    """5^-q (rounded up, scaled to 125 significant bits above its leading bit) for q in
    0..341 and 5^i (its leading 125 bits) for i in 0..325, as (low, high) 64-bit halves."""
    inv = np.empty((342, 2), dtype=np.uint64)
    for q in range(342):
        p = 5 ** q
        v = (1 << (p.bit_length() - 1 + _POW5_INV_BITCOUNT)) // p + 1
        inv[q] = (v & _M64, v >> 64)
    pos = np.empty((326, 2), dtype=np.uint64)
    for i in range(326):
        p = 5 ** i
        s = p.bit_length() - _POW5_BITCOUNT
        v = p >> s if s >= 0 else p << -s
        pos[i] = (v & _M64, v >> 64)
    return inv, pos


_POW5_INV, _POW5 = _tables()
_U32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)


@njit(cache=True, nogil=True, inline="always")
def _umul128(a, b):
    """(high, low) 64-bit halves of the 128-bit product of two uint64."""
    a_lo, a_hi = a & _U32, a >> _S32
    b_lo, b_hi = b & _U32, b >> _S32
    b00 = a_lo * b_lo
    b01 = a_lo * b_hi
    b10 = a_hi * b_lo
    b11 = a_hi * b_hi
    mid1 = b10 + (b00 >> _S32)
    mid2 = b01 + (mid1 & _U32)
    high = b11 + (mid1 >> _S32) + (mid2 >> _S32)
    low = ((mid2 & _U32) << _S32) | (b00 & _U32)
    return high, low


@njit(cache=True, nogil=True, inline="always")
def _mul_shift(m, mul_lo, mul_hi, j):
    """(m x mul) >> j for a 128-bit ``mul`` and 64 < j < 128: the 192-bit product's bits
    j .. j+63 (they fit 64 bits here)."""
    high1, low1 = _umul128(m, mul_hi)
    high0, _low0 = _umul128(m, mul_lo)
    s = high0 + low1
    if s < high0:
        high1 += np.uint64(1)
    d = np.uint64(j - 64)
    return np.int64((high1 << (np.uint64(64) - d)) | (s >> d))


@njit(cache=True, nogil=True, inline="always")
def _pow5_factor(v):
    n = 0
    while v > 0 and v % 5 == 0:
        v //= 5
        n += 1
    return n


@njit(cache=True, nogil=True)
def shortest(bits):
    """The shortest-nearest decimal of the finite, non-zero double of IEEE ``bits``
    (int64, sign ignored): (digits as an integer, decimal exponent of its last digit)."""
    ieee_m = bits & ((np.int64(1) << 52) - 1)
    ieee_e = (bits >> 52) & 0x7FF
    if ieee_e == 0:
        e2 = 1 - 1023 - 52 - 2
        m2 = ieee_m
    else:
        e2 = ieee_e - 1023 - 52 - 2
        m2 = (np.int64(1) << 52) | ieee_m
    even = (m2 & 1) == 0
    mv = 4 * m2
    mm_shift = 1 if (ieee_m != 0 or ieee_e <= 1) else 0
    vm_tz = False
    vr_tz = False
    if e2 >= 0:
        q = ((e2 * 78913) >> 18) - (1 if e2 > 3 else 0)          # log10(2^e2), floor
        e10 = q
        k = _POW5_INV_BITCOUNT + (((q * 1217359) >> 19) + 1) - 1
        i = -e2 + q + k
        lo, hi = _POW5_INV[q, 0], _POW5_INV[q, 1]
        vr = _mul_shift(np.uint64(4 * m2), lo, hi, i)
        vp = _mul_shift(np.uint64(4 * m2 + 2), lo, hi, i)
        vm = _mul_shift(np.uint64(4 * m2 - 1 - mm_shift), lo, hi, i)
        if q <= 21:
            if mv % 5 == 0:
                vr_tz = _pow5_factor(mv) >= q
            elif even:
                vm_tz = _pow5_factor(mv - 1 - mm_shift) >= q
            else:
                vp -= 1 if _pow5_factor(mv + 2) >= q else 0
    else:
        q = (((-e2) * 732923) >> 20) - (1 if -e2 > 1 else 0)     # log10(5^-e2), floor
        e10 = q + e2
        i = -e2 - q
        k = (((i * 1217359) >> 19) + 1) - _POW5_BITCOUNT
        j = q - k
        lo, hi = _POW5[i, 0], _POW5[i, 1]
        vr = _mul_shift(np.uint64(4 * m2), lo, hi, j)
        vp = _mul_shift(np.uint64(4 * m2 + 2), lo, hi, j)
        vm = _mul_shift(np.uint64(4 * m2 - 1 - mm_shift), lo, hi, j)
        if q <= 1:
            vr_tz = True
            if even:
                vm_tz = mm_shift == 1
            else:
                vp -= 1
        elif q < 63:
            vr_tz = (mv & ((np.int64(1) << q) - 1)) == 0
    removed = 0
    last = 0
    if vm_tz or vr_tz:
        while vp // 10 > vm // 10:
            vm_tz = vm_tz and vm % 10 == 0
            vr_tz = vr_tz and last == 0
            last = vr % 10
            vr, vp, vm = vr // 10, vp // 10, vm // 10
            removed += 1
        if vm_tz:
            while vm % 10 == 0:
                vr_tz = vr_tz and last == 0
                last = vr % 10
                vr, vp, vm = vr // 10, vp // 10, vm // 10
                removed += 1
        if vr_tz and last == 5 and vr % 2 == 0:
            last = 4                     # exactly halfway: to even
        out = vr + (1 if ((vr == vm and (not even or not vm_tz)) or last >= 5) else 0)
    else:
        round_up = False
        while vp // 10 > vm // 10:
            round_up = vr % 10 >= 5
            vr, vp, vm = vr // 10, vp // 10, vm // 10
            removed += 1
        out = vr + (1 if (vr == vm or round_up) else 0)
    return out, e10 + removed


@njit(cache=True, nogil=True, inline="always")
def _put_uint(buf, pos, v):
    """Decimal digits of v >= 0 at buf[pos:]; the new pos."""
    n = 1
    t = v
    while t >= 10:
        t //= 10
        n += 1
    p = pos + n - 1
    while True:
        buf[p] = 48 + v % 10
        v //= 10
        if v == 0:
            break
        p -= 1
    return pos + n


@njit(cache=True, nogil=True)
def _put_float(buf, pos, x, bits):
    """``repr(x)`` of a float (``bits``: its IEEE bits as int64) at buf[pos:] (ASCII); the
    new pos."""
    if x != x:
        buf[pos], buf[pos + 1], buf[pos + 2] = 110, 97, 110            # nan
        return pos + 3
    if bits < 0:
        buf[pos] = 45                                                   # -
        pos += 1
    if x == np.inf or x == -np.inf:
        buf[pos], buf[pos + 1], buf[pos + 2] = 105, 110, 102            # inf
        return pos + 3
    if x == 0.0:
        buf[pos], buf[pos + 1], buf[pos + 2] = 48, 46, 48               # 0.0
        return pos + 3
    digits, e = shortest(bits & 0x7FFFFFFFFFFFFFFF)
    nd = 1
    t = digits
    while t >= 10:
        t //= 10
        nd += 1
    decpt = e + nd                        # the decimal point after this many digits
    # the digits, most significant first, into the tail of the field
    tmp = pos + MAX_FIELD_BYTES           # (scratch room past the field, always free)
    for k in range(nd - 1, -1, -1):
        buf[tmp + k] = 48 + digits % 10
        digits //= 10
    if -4 < decpt <= 16:
        if decpt <= 0:
            buf[pos], buf[pos + 1] = 48, 46                             # 0.
            pos += 2
            for _ in range(-decpt):
                buf[pos] = 48
                pos += 1
            for k in range(nd):
                buf[pos] = buf[tmp + k]
                pos += 1
        elif decpt >= nd:
            for k in range(nd):
                buf[pos] = buf[tmp + k]
                pos += 1
            for _ in range(decpt - nd):
                buf[pos] = 48
                pos += 1
            buf[pos], buf[pos + 1] = 46, 48                             # .0
            pos += 2
        else:
            for k in range(decpt):
                buf[pos] = buf[tmp + k]
                pos += 1
            buf[pos] = 46
            pos += 1
            for k in range(decpt, nd):
                buf[pos] = buf[tmp + k]
                pos += 1
        return pos
    buf[pos] = buf[tmp]
    pos += 1
    if nd > 1:
        buf[pos] = 46
        pos += 1
        for k in range(1, nd):
            buf[pos] = buf[tmp + k]
            pos += 1
    exp = decpt - 1
    buf[pos] = 101                                                      # e
    buf[pos + 1] = 45 if exp < 0 else 43
    pos += 2
    if exp < 0:
        exp = -exp
    if exp < 10:
        buf[pos] = 48
        pos += 1
    return _put_uint(buf, pos, exp)


_SIG = types.int64(types.float64[:, ::1], types.int64[:, ::1], types.boolean[::1],
                   types.uint8[::1])


@njit(_SIG, cache=True, nogil=True)
def _format_rows(block, bits, is_int, buf):
    pos = 0
    rows, cols = block.shape
    for r in range(rows):
        for c in range(cols):
            x = block[r, c]
            if is_int[c]:
                v = np.int64(x)           # int(x): toward zero (finite, checked by the log)
                if v < 0:
                    buf[pos] = 45
                    pos += 1
                    v = -v
                pos = _put_uint(buf, pos, v)
            else:
                pos = _put_float(buf, pos, x, bits[r, c])
            buf[pos] = 44 if c + 1 < cols else 10                       # , or newline
            pos += 1
    return pos


def format_rows(block: np.ndarray, is_int: np.ndarray) -> bytes:
    """The CSV lines of ``block`` (rows x columns, float64): each value as ``repr`` gives
    it, ``int(x)`` for the columns where ``is_int`` (bool per column) is set, comma
    separated, one line per row. Integer columns must be finite and within int64."""
    block = np.ascontiguousarray(block, dtype=np.float64)
    is_int = np.ascontiguousarray(is_int, dtype=np.bool_)
    if block.ndim != 2 or is_int.shape != (block.shape[1],):
        raise ValueError(f"format_rows: block {block.shape} and is_int {is_int.shape} do not "
                         "match")
    buf = np.empty(block.size * (MAX_FIELD_BYTES + 1) + 2 * MAX_FIELD_BYTES, dtype=np.uint8)
    n = _format_rows(block, block.view(np.int64), is_int, buf)
    return buf[:n].tobytes()


def format_rows_py(block: np.ndarray, is_int: np.ndarray) -> bytes:
    """:func:`format_rows` in Python (``%r``, Python's unbounded ``int``): the reference it is
    tested against, and the log's path for an integer column beyond int64. Between rows the
    GIL is released (``sched_yield``): the control loop never waits behind a block."""
    ints = [i for i, f in enumerate(is_int) if f]
    fmt = ",".join(["%r"] * block.shape[1]) + "\n"
    parts, yield_ = [], os.sched_yield
    for row in block.tolist():
        for i in ints:
            row[i] = int(row[i])
        parts.append(fmt % tuple(row))
        yield_()
    return "".join(parts).encode("ascii")
