"""Vehicle parameters of the aerial manipulator (paper Table 1) and the vehicle file.

A vehicle file is YAML with a ``model:`` section holding :class:`UamParams` keys (unit in
every name) and an optional ``propulsion:`` section read by the simulator. Unknown keys are
errors naming the file and the key; ranges are checked.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from uam_offboard.config import from_mapping, load_yaml, param
from uam_offboard.errors import ConfigError

__all__ = ["UamParams", "load_vehicle_file", "VEHICLE_SECTIONS"]

VEHICLE_SECTIONS = ("model", "propulsion")


@dataclass(frozen=True)
class UamParams:
    """Rigid-body parameters of quadrotor + planar 2-link arm (defaults: paper Table 1).

    Arm geometry (issue #2): joint 1 at the body COM plus ``arm_mount_offset_m`` (body FLU),
    both joint axes along body y, phi1 = phi2 = 0 hanging along -z_b, link COMs at
    mid-length, each link's long axis is its own z axis (Table 1's I_z,i = 0).
    """

    body_mass_kg: float = param(1.8, unit="kg", doc="quadrotor mass m (Table 1)",
                                lo=0.0, lo_open=True, hi=100.0)
    body_inertia_kg_m2: tuple[float, float, float] = param(
        (1.24, 1.24, 2.48), unit="kg m^2", doc="quadrotor principal inertia Ixx, Iyy, Izz",
        lo=0.0, lo_open=True, hi=100.0, length=3)
    link1_mass_kg: float = param(0.5, unit="kg", doc="link 1 mass m_1", lo=0.0, hi=50.0)
    link1_inertia_kg_m2: tuple[float, float, float] = param(
        (1e-3, 1e-3, 0.0), unit="kg m^2", doc="link 1 inertia Ix1, Iy1, Iz1 (z = long axis)",
        lo=0.0, hi=10.0, length=3)
    link1_length_m: float = param(0.15, unit="m", doc="link 1 length l_1",
                                  lo=0.0, lo_open=True, hi=5.0)
    link2_mass_kg: float = param(0.5, unit="kg", doc="link 2 mass m_2", lo=0.0, hi=50.0)
    link2_inertia_kg_m2: tuple[float, float, float] = param(
        (1e-3, 1e-3, 0.0), unit="kg m^2", doc="link 2 inertia Ix2, Iy2, Iz2 (z = long axis)",
        lo=0.0, hi=10.0, length=3)
    link2_length_m: float = param(0.15, unit="m", doc="link 2 length l_2",
                                  lo=0.0, lo_open=True, hi=5.0)
    arm_mount_offset_m: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), unit="m", doc="joint 1 position from the body COM, body FLU",
        lo=-2.0, hi=2.0, length=3)
    gravity_m_s2: float = param(9.81, unit="m/s^2", doc="gravitational acceleration g",
                                lo=0.0, hi=30.0)

    @classmethod
    def paper(cls) -> UamParams:
        """Table 1 of the paper (and g = 9.81 m/s^2, mounting offset 0)."""
        return cls()

    @classmethod
    def from_yaml(cls, path: str | Path) -> UamParams:
        return load_vehicle_file(path)[0]

    @property
    def total_mass_kg(self) -> float:
        return self.body_mass_kg + self.link1_mass_kg + self.link2_mass_kg

    def replace(self, **changes) -> UamParams:
        d = asdict(self)
        d.update(changes)
        return UamParams(**d)

    def as_vector(self) -> np.ndarray:
        """Parameter vector in the layout of model/_generated.PRM_NAMES."""
        Ib, I1, I2 = self.body_inertia_kg_m2, self.link1_inertia_kg_m2, self.link2_inertia_kg_m2
        v = [self.body_mass_kg, *Ib, self.link1_mass_kg, *I1, self.link1_length_m,
             self.link2_mass_kg, *I2, self.link2_length_m, *self.arm_mount_offset_m,
             self.gravity_m_s2]
        out = np.asarray(v, dtype=np.float64)
        assert out.shape == (18,) and all(math.isfinite(x) for x in out)
        return out


def load_vehicle_file(path: str | Path) -> tuple[UamParams, dict]:
    """Read a vehicle file: returns (UamParams, raw ``propulsion`` mapping or {})."""
    data, lines = load_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), None, "expected a mapping with sections "
                          f"{list(VEHICLE_SECTIONS)}", data)
    for k in data:
        if k not in VEHICLE_SECTIONS:
            raise ConfigError(str(path), str(k), f"unknown section; expected one of "
                              f"{list(VEHICLE_SECTIONS)}", has_got=False, line=lines.get(str(k)))
    model = from_mapping(UamParams, data.get("model") or {}, file=str(path), prefix="model",
                         lines=lines)
    prop = data.get("propulsion") or {}
    if not isinstance(prop, dict):
        raise ConfigError(str(path), "propulsion", "expected a mapping", prop,
                          lines.get("propulsion"))
    return model, prop
