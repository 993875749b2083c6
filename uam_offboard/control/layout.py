"""Named layouts of the flat vectors the compiled kernels exchange (issue 14 item 5).

The kernels take gains, reference, persistent state and outputs as flat float64 vectors
(numba's fastest form). Their layouts are not kept by hand: each is generated here from the
dataclass that owns the fields, as a namedtuple of offsets that numba freezes into the
machine code as constants (``g[base + GAIN.sm_c + i]``, ``out[OUT.thrust_n]``):

- ``GAIN`` (one loop) from ``SurfaceGains``, ``SmGains``, ``SmpidGains`` and ``RbfGains``
  (prefixes ``sf_``, ``sm_``, ``pid_``, ``rbf_``), with the few derived entries the kernels
  want precomputed (``sf_inv_beta`` = 1/beta, ``sf_munu`` = mu/nu, ``rbf_inv_delta``);
  ``GLOBAL`` holds the two loops' bases (``pos``, ``att``) and the scalar settings of
  ``ControllerConfig``;
- ``REF`` from ``Reference``; ``OUT`` from ``ControlOutput`` (every vector field except
  ``reason``); ``STATE`` is the kernels' own memory, declared here.

Adding a gain = adding a field to its dataclass (and reading it in the kernel by name);
``pack_gains`` and the offsets follow. Every field name of ``OUT`` carries its unit and
frame (``nwu`` world, ``flu`` body, ``zyx`` Euler angles, ``euler`` generalised Euler
coordinates).
"""

from __future__ import annotations

import dataclasses
import math
from collections import namedtuple
from collections.abc import Callable

import numpy as np

from uam_offboard.control.config import (
    CONTROLLERS,
    ControllerConfig,
    RbfGains,
    SmGains,
    SmpidGains,
    SurfaceGains,
)
from uam_offboard.control.types import Reference

__all__ = ["Layout", "make_layout", "GAIN", "GLOBAL", "REF", "OUT", "STATE", "N_GAINS",
           "N_REF", "N_OUT", "N_STATE", "LOOP_FIELDS", "GLOBAL_FIELDS", "OUT_FIELDS",
           "pack_gains", "pack_reference", "KIND", "VARIANT"]


@dataclasses.dataclass(frozen=True)
class Layout:
    """Offsets (a namedtuple, numba-constant) and sizes of a flat vector's fields."""

    off: tuple
    sizes: dict
    size: int

    def slice(self, name: str) -> slice:
        o = getattr(self.off, name)
        return slice(o, o + self.sizes[name])


def make_layout(typename: str, fields: list[tuple[str, int]]) -> Layout:
    names = [n for n, _ in fields]
    if len(set(names)) != len(names):
        raise ValueError(f"{typename}: duplicate field names")
    offs, o = [], 0
    for _, k in fields:
        offs.append(o)
        o += k
    nt = namedtuple(typename, names)
    return Layout(off=nt(*offs), sizes=dict(fields), size=o)


def _size(value) -> int:
    return len(value) if isinstance(value, tuple) else 1


# ----------------------------------------------------------------------------- gains
# (kernel field name, size, value getter) per loop, generated from the gain dataclasses;
# DERIVED replaces a dataclass field by what the kernel wants (None = not in the vector)
_DERIVED: dict[tuple[type, str], tuple[str, Callable] | None] = {
    (SurfaceGains, "beta"): ("inv_beta", lambda g: tuple(1.0 / v for v in g.beta)),
    (SurfaceGains, "mu"): ("munu", lambda g: g.mu / g.nu),
    (SurfaceGains, "nu"): None,
    (SurfaceGains, "boundary_layer"): ("bl", lambda g: g.boundary_layer),
    (SmGains, "boundary_layer"): ("bl", lambda g: g.boundary_layer),
    (SmpidGains, "boundary_layer"): ("bl", lambda g: g.boundary_layer),
    (RbfGains, "delta"): ("inv_delta", lambda g: 1.0 / g.delta),
    (RbfGains, "centers_e"): None,        # the centres are their own (2, n) array
    (RbfGains, "centers_edot"): None,
}
# (prefix, dataclass, ControllerConfig attribute for the position loop, ... attitude loop)
_GROUPS = (("sf", SurfaceGains, "position", "attitude"),
           ("sm", SmGains, "sm_position", "sm_attitude"),
           ("pid", SmpidGains, "smpid_position", "smpid_attitude"),
           ("rbf", RbfGains, "rbf_position", "rbf_attitude"))


def _loop_fields() -> list[tuple[str, int, str, Callable]]:
    out = []
    for prefix, cls, _, _ in _GROUPS:
        default = cls()
        for f in dataclasses.fields(cls):
            d = _DERIVED.get((cls, f.name), (f.name, None))
            if d is None:
                continue
            name, get = d
            get = get or (lambda g, n=f.name: getattr(g, n))
            out.append((f"{prefix}_{name}", _size(get(default)), prefix, get))
    return out


LOOP_FIELDS = _loop_fields()
GAIN_LAYOUT = make_layout("Gain", [(n, k) for n, k, _, _ in LOOP_FIELDS])
GAIN = GAIN_LAYOUT.off
LOOP = GAIN_LAYOUT.size

KIND = namedtuple("Kind", [c.upper() for c in CONTROLLERS])(*range(len(CONTROLLERS)))
VARIANT = namedtuple("Variant", ["FULL", "UNDERACTUATED"])(0, 1)

# scalar settings of ControllerConfig: (kernel name, getter)
GLOBAL_FIELDS: list[tuple[str, Callable]] = [
    ("max_tilt_rad", lambda c: math.radians(c.max_tilt_deg)),
    ("thrust_min_n", lambda c: c.thrust_min_n),
    ("thrust_max_n", lambda c: c.thrust_max_n),
    ("cmd_filter_wn_rad_s", lambda c: c.cmd_filter_wn_rad_s),
    ("cmd_filter_zeta", lambda c: c.cmd_filter_zeta),
    ("use_com", lambda c: 1.0 if c.use_com else 0.0),
    ("kind", lambda c: float(CONTROLLERS.index(c.name))),
    ("variant", lambda c: float(VARIANT.FULL if c.variant == "full" else VARIANT.UNDERACTUATED)),
    ("position_error_limit_m", lambda c: c.position_error_limit_m),
]
_covered = {"name", "variant", "use_com", "max_tilt_deg"} | {n for n, _ in GLOBAL_FIELDS} \
    | {g[2] for g in _GROUPS} | {g[3] for g in _GROUPS}
_missing = [f.name for f in dataclasses.fields(ControllerConfig) if f.name not in _covered]
if _missing:  # a new ControllerConfig field must say how it reaches the kernels
    raise RuntimeError(f"control/layout.py: ControllerConfig fields without a layout entry: {_missing}")

GLOBAL_LAYOUT = make_layout("Global", [("pos", LOOP), ("att", LOOP)]
                            + [(n, 1) for n, _ in GLOBAL_FIELDS])
GLOBAL = GLOBAL_LAYOUT.off
N_GAINS = GLOBAL_LAYOUT.size


def pack_gains(cfg: ControllerConfig):
    """The flat gain vector of ``cfg`` (layout GLOBAL / GAIN)."""
    g = np.zeros(N_GAINS)
    for base, which in ((GLOBAL.pos, 2), (GLOBAL.att, 3)):
        groups = {grp[0]: getattr(cfg, grp[which]) for grp in _GROUPS}
        for name, k, prefix, get in LOOP_FIELDS:
            o = base + getattr(GAIN, name)
            g[o:o + k] = get(groups[prefix])
    for name, get in GLOBAL_FIELDS:
        g[getattr(GLOBAL, name)] = get(cfg)
    return g


# ----------------------------------------------------------------------------- reference
REF_LAYOUT = make_layout("Ref", [(f.name, int(np.size(getattr(Reference(), f.name))))
                                 for f in dataclasses.fields(Reference)])
REF = REF_LAYOUT.off
N_REF = REF_LAYOUT.size


def pack_reference(ref: Reference, out=None):
    r = np.empty(N_REF) if out is None else out
    for f in dataclasses.fields(Reference):
        r[REF_LAYOUT.slice(f.name)] = getattr(ref, f.name)
    return r


# ----------------------------------------------------------------------------- outputs
# (name, size, doc): the order of ControlOutput's vector fields (controller.py builds the
# dataclass from this list, so the two cannot drift apart)
OUT_FIELDS: list[tuple[str, int, str]] = [
    ("tau_p_nwu_n", 3, "commanded generalised force on p (Eq. 19), N, world NWU"),
    ("tau_phi_euler_nm", 3, "generalised torque on the Euler coordinates (Eq. 25), N m"),
    ("euler_d_zyx_rad", 3, "desired attitude, ZYX Euler (Eq. 22), rad"),
    ("euler_d_filtered_zyx_rad", 3, "the command filter's Phi_d, rad"),
    ("thrust_n", 1, "collective thrust ||limited force|| (Eq. 20), N, along body z"),
    ("torque_b_flu_nm", 3, "body torques of tau_Phi (Eq. 2), N m, body FLU"),
    ("s_pos_nwu_m_s", 3, "position sliding variable (Eq. 17), m/s"),
    ("s_att_rad_s", 3, "attitude sliding variable, rad/s"),
    ("f_hat_pos_nwu_m_s2", 3, "RBF disturbance-acceleration estimate (Eq. 28), m/s^2, NWU"),
    ("f_hat_att_rad_s2", 3, "RBF attitude estimate (Eq. 38 reads it through M22), rad/s^2"),
    ("e_pos_nwu_m", 3, "position error fed to the law (Eq. 16; COM-based underactuated), m"),
    ("e_att_zyx_rad", 3, "attitude error Phi_d,filtered - Phi, rad"),
    ("valid", 1, "1 = valid output, 0 = send nothing"),
    ("quat_d_nwu_flu", 4, "desired attitude, world NWU <- body FLU, w first"),
    ("acc_cmd_nwu_m_s2", 3, "pddot of Eq. (18) (feed-forward + law), m/s^2, NWU"),
    ("limited", 1, "1 = a tilt/thrust limit was active"),
    ("edot_pos_nwu_m_s", 3, "derivative of e_pos, m/s, NWU"),
    ("force_limited_nwu_n", 3, "tau_p after the tilt and thrust limits, N, NWU"),
]
OUT_LAYOUT = make_layout("Out", [(n, k) for n, k, _ in OUT_FIELDS])
OUT = OUT_LAYOUT.off
N_OUT = OUT_LAYOUT.size

# ----------------------------------------------------------------------------- state
STATE_LAYOUT = make_layout("State", [
    ("int_pos_m_s", 3),             # SMPID integral of e_pos
    ("int_att_rad_s", 3),           # SMPID integral of e_att
    ("filt_euler_zyx_rad", 3),      # command filter: Phi_d
    ("filt_rate_zyx_rad_s", 3),     # command filter: dPhi_d/dt
    ("filt_init", 1),               # 1 once the filter has started
    ("limited", 1),                 # anti-windup flag of the last step (underactuated)
])
STATE = STATE_LAYOUT.off
N_STATE = STATE_LAYOUT.size
