"""The geofence, as PX4's navigator checks it (``src/modules/navigator/geofence.cpp``).

Fence items (mission_type FENCE): MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION /
_EXCLUSION (5001 / 5002, param1 = vertex count of the polygon, consecutive items),
MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION (5003 / 5004, param1 = radius),
MAV_CMD_NAV_FENCE_RETURN_POINT (5000, kept, not used). PX4's rule
(``Geofence::isInsidePolygonOrCircle``): the vehicle is inside when it is inside at least
one inclusion area (if there are any) and outside every exclusion area. ``GF_MAX_HOR_DIST``
/ ``GF_MAX_VER_DIST`` (> 0) add a cylinder about home. Shapes are projected about the sim's
Home into local NED (flat earth, as the rest of the sim).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["Fence", "fence_from_items"]

POLY_IN = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
POLY_EX = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRC_IN = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRC_EX = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RETURN_POINT = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT


@dataclass(frozen=True)
class Fence:
    polygons: tuple = ()           # ((inclusion: bool, ndarray (n, 2) NE), ...)
    circles: tuple = ()            # ((inclusion: bool, centre NE ndarray, radius), ...)

    @property
    def empty(self) -> bool:
        return not self.polygons and not self.circles

    def inside(self, pos_ned_m) -> bool:
        p = np.asarray(pos_ned_m, dtype=float)[:2]
        had_inclusion = inside_inclusion = False
        for inclusion, poly in self.polygons:
            hit = _in_polygon(p, poly)
            if inclusion:
                had_inclusion = True
                inside_inclusion |= hit
            elif hit:
                return False
        for inclusion, c, r in self.circles:
            hit = float(np.hypot(*(p - c))) <= r
            if inclusion:
                had_inclusion = True
                inside_inclusion |= hit
            elif hit:
                return False
        return inside_inclusion or not had_inclusion


def _in_polygon(p, poly) -> bool:
    """Even-odd rule (PX4 ``insidePolygon``)."""
    inside = False
    n = len(poly)
    j = n - 1
    for i in range(n):
        yi, xi = poly[i][1], poly[i][0]
        yj, xj = poly[j][1], poly[j][0]
        if (xi > p[0]) != (xj > p[0]):
            y_cross = (yj - yi) * (p[0] - xi) / (xj - xi) + yi
            if p[1] < y_cross:
                inside = not inside
        j = i
    return inside


def fence_from_items(items, home) -> tuple[Fence | None, str | None]:
    """Fence items -> (Fence, None), or (None, why) for an invalid upload."""
    polys, circles = [], []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (POLY_IN, POLY_EX):
            n = int(it.param1) if math.isfinite(it.param1) else 0
            if n < 3 or i + n > len(items):
                return None, f"Geofence: polygon at item {i} needs >= 3 vertices"
            verts = items[i:i + n]
            if any(v.command != it.command or int(v.param1) != n for v in verts):
                return None, f"Geofence: polygon at item {i} is broken"
            ne = np.array([home.to_local(v.lat_deg, v.lon_deg, home.alt_m)[:2] for v in verts])
            polys.append((it.command == POLY_IN, ne))
            i += n
            continue
        if it.command in (CIRC_IN, CIRC_EX):
            if not (math.isfinite(it.param1) and it.param1 > 0):
                return None, f"Geofence: circle at item {i} needs a radius"
            c = home.to_local(it.lat_deg, it.lon_deg, home.alt_m)[:2]
            circles.append((it.command == CIRC_IN, c, float(it.param1)))
        elif it.command != RETURN_POINT:
            return None, f"Geofence: item {i} command {it.command} not a fence item"
        i += 1
    return Fence(tuple(polys), tuple(circles)), None
