"""Kernels a reader can change (issue 14 item 5): the flat vectors' layouts come from the
dataclasses, the outputs carry units and frames in their names (old names still read), and
numba's cache is keyed by every kernel source, so editing a helper needs no manual wipe."""

from __future__ import annotations

import dataclasses
import os
import shutil

import numpy as np
import pytest

from uam_offboard import _numba_cache as NC
from uam_offboard.control import Reference, UamController, VehicleState, default_config
from uam_offboard.control import kernels as K
from uam_offboard.control import layout as L
from uam_offboard.control.config import RbfGains, SmGains, SmpidGains, SurfaceGains
from uam_offboard.control.controller import OUTPUT_ALIASES, ControlOutput


def test_gain_layout_is_generated_from_the_dataclasses_and_packed_by_name():
    names = set(L.GAIN._fields)
    for prefix, cls in (("sf", SurfaceGains), ("sm", SmGains), ("pid", SmpidGains), ("rbf", RbfGains)):
        for f in dataclasses.fields(cls):
            if f.name in ("nu", "centers_e", "centers_edot"):
                continue
            derived = {"beta": "inv_beta", "mu": "munu", "boundary_layer": "bl", "delta": "inv_delta"}
            assert f"{prefix}_{derived.get(f.name, f.name)}" in names, (cls.__name__, f.name)
    cfg = dataclasses.replace(
        default_config("cngftsm", "full"),
        position=SurfaceGains(alpha=(1.0, 2.0, 3.0), beta=(4.0, 5.0, 8.0), mu=7, nu=3),
        sm_attitude=SmGains(c=(9.0, 10.0, 11.0), eps=(0.5, 0.6, 0.7)),
        smpid_position=SmpidGains(i_max=2.5), rbf_attitude=RbfGains(delta=4.0, sigma=0.25),
        max_tilt_deg=30.0, position_error_limit_m=0.7)
    g = L.pack_gains(cfg)
    P, A = L.GLOBAL.pos, L.GLOBAL.att
    np.testing.assert_array_equal(g[P + L.GAIN.sf_alpha:P + L.GAIN.sf_alpha + 3], [1, 2, 3])
    np.testing.assert_allclose(g[P + L.GAIN.sf_inv_beta:P + L.GAIN.sf_inv_beta + 3], [0.25, 0.2, 0.125])
    assert g[P + L.GAIN.sf_munu] == pytest.approx(7 / 3)
    np.testing.assert_array_equal(g[A + L.GAIN.sm_c:A + L.GAIN.sm_c + 3], [9, 10, 11])
    np.testing.assert_array_equal(g[A + L.GAIN.sm_eps:A + L.GAIN.sm_eps + 3], [0.5, 0.6, 0.7])
    assert g[P + L.GAIN.pid_i_max] == 2.5
    assert g[A + L.GAIN.rbf_inv_delta] == 0.25 and g[A + L.GAIN.rbf_sigma] == 0.25
    assert g[L.GLOBAL.max_tilt_rad] == pytest.approx(np.radians(30.0))
    assert g[L.GLOBAL.position_error_limit_m] == 0.7
    assert g[L.GLOBAL.kind] == L.KIND.CNGFTSM and g[L.GLOBAL.variant] == L.VARIANT.FULL
    assert L.GLOBAL.att == L.GLOBAL.pos + L.LOOP and L.N_GAINS == 2 * L.LOOP + len(L.GLOBAL_FIELDS)


def test_reference_layout_follows_the_reference_dataclass():
    ref = Reference(pos_m=np.array([1.0, 2, 3]), vel_m_s=np.array([4.0, 5, 6]), yaw_rad=0.7,
                    arm_acc_rad_s2=np.array([8.0, 9.0]))
    r = L.pack_reference(ref)
    assert r.shape == (L.N_REF,) == (17,)
    np.testing.assert_array_equal(r[L.REF_LAYOUT.slice("vel_m_s")], [4, 5, 6])
    assert r[L.REF.yaw_rad] == 0.7
    np.testing.assert_array_equal(r[L.REF_LAYOUT.slice("arm_acc_rad_s2")], [8, 9])


def test_outputs_carry_units_and_frames_and_the_old_names_still_read():
    units = ("_n", "_nm", "_rad", "_m", "_m_s", "_m_s2", "_rad_s", "_rad_s2", "_flu")
    for name, _k, _ in L.OUT_FIELDS:
        assert name in ("valid", "limited") or name.endswith(units), name
    out = UamController(default_config("cngftsm", "full")).step(
        0.0, VehicleState(), Reference(pos_m=np.array([0.1, 0.0, 0.2])), 1e-3)
    assert isinstance(out, ControlOutput) and out.valid
    for old, new in OUTPUT_ALIASES.items():
        np.testing.assert_array_equal(getattr(out, old), getattr(out, new))
    np.testing.assert_allclose(out.acc_cmd_nwu_m_s2, out.tau_p_nwu_n / 2.8 - [0, 0, 9.81], atol=1e-9)
    assert out.thrust_n == pytest.approx(np.linalg.norm(out.force_limited_nwu_n))


def test_cache_key_covers_every_kernel_source_and_changes_with_any_of_them(tmp_path):
    rel = {str(p.relative_to(NC.PKG)) for p in NC.kernel_sources()}
    assert {"rotations.py", "model/_generated.py", "control/kernels.py", "control/layout.py",
            "model/plant.py", "study/runner.py"} <= rel
    assert "cli.py" not in rel                 # a plain module without kernels is not in it
    root = tmp_path / "pkg"
    for r in ("rotations.py", "control/layout.py", "control/kernels.py", "cli.py"):
        (root / r).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(NC.PKG / r, root / r)
    h0 = NC.sources_hash(root)
    (root / "cli.py").write_text("# not a kernel source\n")
    assert NC.sources_hash(root) == h0
    with open(root / "control/layout.py", "a") as f:   # an offset table the kernels inline
        f.write("\n# edited\n")
    h1 = NC.sources_hash(root)
    assert h1 != h0
    with open(root / "rotations.py", "a") as f:        # a helper another module inlines
        f.write("\n# edited\n")
    assert NC.sources_hash(root) not in (h0, h1)


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="needs the JIT")
def test_every_package_kernel_caches_under_the_sources_hash_directory():
    root = NC.cache_root()
    assert root.name.endswith(NC.sources_hash()) and root.is_dir()
    from uam_offboard import rotations

    for disp in (K.controller_step, K.sat_or_sign, rotations.euler_from_R_into):
        loc = disp._cache._impl.locator
        assert type(loc).__name__ == "PackageSourcesLocator"
        assert loc.get_cache_path().startswith(str(root))
        assert loc.get_source_stamp() == NC.sources_hash()
    # a function outside the package keeps numba's own locators
    def outside(x):
        return x + 1

    loc_cls = NC._state["locator"]
    assert loc_cls.from_function(outside, __file__) is None


# ----------------------------------------------------------------------------- fused step
def _old_step(ctl: UamController, t, state, ref, dt, adapt):
    """The path before control/fused.py: state_to_q (np.linalg.solve of Q), pack_reference,
    the kernel; the lead in Python (UamController.led_attitude as it was)."""
    from uam_offboard.control.controller import state_to_q

    q, qd = state_to_q(state)
    o = ctl.step_raw(t, dt, q, qd, L.pack_reference(ref), adapt)
    return o.copy()


def _old_lead(ctl: UamController, lead_s, max_tilt_deg):
    import math

    eul = ctl.out[K.OUT.euler_d_zyx_rad:K.OUT.euler_d_zyx_rad + 3].copy()
    if lead_s <= 0.0 or ctl.state[K.STATE.filt_init] < 0.5:
        return eul
    eul += lead_s * ctl.state[K.STATE.filt_rate_zyx_rad_s:K.STATE.filt_rate_zyx_rad_s + 3]
    lim = math.cos(math.radians(max_tilt_deg))
    if math.cos(eul[0]) * math.cos(eul[1]) < lim:
        lo, hi = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if math.cos(mid * eul[0]) * math.cos(mid * eul[1]) >= lim:
                lo = mid
            else:
                hi = mid
        eul[0] *= lo
        eul[1] *= lo
    return eul


def _sequence(n=600, seed=3):
    """A recorded-like sequence: a vehicle swinging through a wind gust, the arm moving,
    big attitudes (the lead's tilt scaling runs), with a few refused inputs among them."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        t = 0.004 * k
        st = VehicleState(t_s=t, pos_m=np.array([0.3 * np.sin(t), 0.2 * np.cos(2 * t), 1.0 + 0.1 * t]),
                          vel_m_s=rng.normal(0, 0.3, 3),
                          euler_rad=np.array([0.5 * np.sin(3 * t), 0.4 * np.cos(2 * t), 0.2 * t]),
                          omega_b_rad_s=rng.normal(0, 0.8, 3),
                          arm_rad=np.array([0.3 * np.sin(t), -0.2]), arm_rate_rad_s=rng.normal(0, 0.1, 2))
        ref = Reference(pos_m=np.array([0.5, -0.3, 1.2]), vel_m_s=rng.normal(0, 0.2, 3),
                        acc_m_s2=rng.normal(0, 0.5, 3), yaw_rad=0.1, yaw_rate_rad_s=0.05,
                        arm_rad=np.array([0.2, 0.1]), arm_rate_rad_s=np.zeros(2),
                        arm_acc_rad_s2=np.zeros(2))
        if k % 97 == 50:
            st.pos_m[1] = np.nan            # refused: nothing may change
        yield t, st, ref, (0.004 if k % 13 else 0.006), k > 100


@pytest.mark.parametrize("name", ["cngftsm", "smpid", "ngftsm"])
def test_fused_step_matches_the_previous_path_on_a_recorded_sequence(name):
    """UamController.step / step_packed (one compiled call: Q^-1 in closed form, the
    reference packed in the kernel) against the previous path (np.linalg.solve, Python
    packing) in lockstep: outputs, RBF weights, integrators and filters agree within float
    rounding (the closed-form inverse rounds differently from LAPACK's), the lead exactly."""
    cfg = default_config(name, "underactuated")
    new, old = (UamController(cfg, attitude_loop=False) for _ in range(2))
    for t, st, ref, dt, adapt in _sequence():
        reason = new.step_packed(t, st, ref, dt, adapt=adapt)
        o_old = _old_step(old, t, st, ref, dt, adapt)
        assert (reason == "") == (o_old[K.OUT.valid] > 0.5)
        np.testing.assert_allclose(new.out, o_old, rtol=1e-9, atol=1e-11, equal_nan=True)
        np.testing.assert_allclose(new.W_pos, old.W_pos, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(new.state, old.state, rtol=1e-9, atol=1e-12)
        for lead in (0.0, 0.08, 0.8):
            np.testing.assert_allclose(new.led_attitude(lead, 20.0), _old_lead(new, lead, 20.0),
                                       rtol=0, atol=0, equal_nan=True)
    wrapped = new.step(1.0, st, ref, 0.004)
    assert wrapped.valid and wrapped.thrust_n == new.out[K.OUT.thrust_n]


def test_fused_step_refuses_wrong_sizes_and_reads_lists():
    ctl = UamController()
    bad = VehicleState(pos_m=np.zeros(2))
    out = ctl.step(0.0, bad, Reference(), 1e-3)
    assert not out.valid and "expected pos/vel/euler/omega of 3" in out.reason
    assert np.all(np.isnan(ctl.out[:K.OUT.valid]))
    with pytest.raises(ValueError, match="reference"):
        ctl.step(0.0, VehicleState(), Reference(arm_rad=np.zeros(3)), 1e-3)
    listed = ctl.step(0.0, VehicleState(pos_m=[0.0, 0.0, 1], vel_m_s=(0, 0, 0)), Reference(), 1e-3)
    assert listed.valid
    flat = VehicleState(euler_rad=np.array([0.0, np.pi / 2, 0.0]))
    flat.euler_rad[1] = np.arccos(0.0)   # cos = 6e-17, not 0: a (badly) convertible state
    assert ctl.step(0.0, flat, Reference(), 1e-3).reason in ("", "non-finite state, reference or dt")
