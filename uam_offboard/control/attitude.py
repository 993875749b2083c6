"""The paper's attitude loop (Eq. 24-25, NGFTSM or CNGFTSM with the attitude RBF) as a
stand-alone controller for an externally given attitude setpoint: what the simulator runs
instead of its PX4-like attitude/rate loops when asked to (``SimVehicle(attitude_controller=
NgftsmAttitude(params))``, ``uam-offboard sim --attitude ngftsm``)."""

from __future__ import annotations

import numpy as np

from uam_offboard.control import kernels as K
from uam_offboard.control.config import ControllerConfig, default_config
from uam_offboard.control.controller import pack_gains
from uam_offboard.model.params import UamParams
from uam_offboard.rotations import quat_to_euler_zyx

__all__ = ["NgftsmAttitude"]


class NgftsmAttitude:
    """``tau_b_flu_nm = ctl(t_s, x_zup, q_sp_zup, thrust_norm)`` (the simulator's plug-in form).

    x_zup is the plant state [q (8), qdot (8)]; q_sp_zup the attitude setpoint (world NWU <-
    body FLU, w first). The command filter of the library supplies Phi_d's derivatives.
    Invalid input returns zero torque and updates nothing.
    """

    def __init__(self, params: UamParams | None = None, config: ControllerConfig | None = None,
                 *, max_dt_s: float = 0.02):
        self.params = params or UamParams.paper()
        self.config = config or default_config("ngftsm", "underactuated")
        self.prm = self.params.as_vector()
        self.g = pack_gains(self.config)
        r = self.config.rbf_attitude
        self.centers = np.array([r.centers_e, r.centers_edot], dtype=np.float64)
        self.W = np.zeros((3, self.centers.shape[1]))
        self.state = np.zeros(K.N_STATE)
        self.out = np.zeros(K.N_OUT)
        self.max_dt_s = max_dt_s
        self._t_last: float | None = None

    def reset(self) -> None:
        self.W[:] = 0.0
        self.state[:] = 0.0
        self._t_last = None

    def __call__(self, t_s: float, x_zup: np.ndarray, q_sp_zup: np.ndarray,
                 thrust_norm: float) -> np.ndarray:
        dt = 0.004 if self._t_last is None else min(max(t_s - self._t_last, 1e-4), self.max_dt_s)
        self._t_last = t_s
        eul = np.asarray(quat_to_euler_zyx(np.asarray(q_sp_zup, dtype=float)), dtype=float)
        x = np.asarray(x_zup, dtype=np.float64)
        ok = K.attitude_step(float(t_s), dt, x[0:8], x[8:16], eul, self.prm, self.g,
                             self.centers, self.W, self.state, thrust_norm > 0.05, self.out)
        if not ok:
            return np.zeros(3)
        return self.out[K.OUT.torque_b_flu_nm:K.OUT.torque_b_flu_nm + 3].copy()
