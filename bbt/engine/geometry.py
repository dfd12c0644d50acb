"""Small geometric helpers shared by the models, the engine and the steering backends."""

from __future__ import annotations

import math

import numpy as np
import shapely

__all__ = ["wrap_angle", "convex_halfplanes"]

_TWO_PI = 2.0 * math.pi


def wrap_angle(theta):
    """Wrap angles (radians) to the half-open interval ``[-pi, pi)``, element-wise.

    Convention at the edge: ``+pi`` (and every odd multiple of ``pi``) maps to ``-pi``;
    ``-pi`` stays ``-pi``; the result is never ``+pi``, including for inputs just below an
    odd multiple of ``-pi``, where ``np.mod`` rounds up to exactly ``2 pi``.  Multiples of
    ``2 pi`` map to ``0``.  A scalar (0-d) input gives a Python float, an array input an
    array of floats of the same shape.
    """
    out = np.mod(np.asarray(theta, dtype=float) + math.pi, _TWO_PI) - math.pi
    # np.mod can round up to exactly 2 pi for tiny negative arguments -> result pi.
    out = np.where(out >= math.pi, out - _TWO_PI, out)
    return float(out) if out.ndim == 0 else out


def convex_halfplanes(poly) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward normals ``a`` (F, 2) and offsets ``b`` (F,) of the convex hull of ``poly``.

    The hull (a shapely polygon's, taken as it is for a convex one) is
    ``{p : a @ p <= b}``, one row per face; faces of zero length are dropped.
    """
    hull = shapely.orient_polygons(poly.convex_hull, exterior_cw=False)
    ring = np.asarray(hull.exterior.coords, dtype=float)
    v0, v1 = ring[:-1], ring[1:]
    e = v1 - v0
    length = np.hypot(e[:, 0], e[:, 1])
    ok = length > 0
    v0, e, length = v0[ok], e[ok], length[ok]
    a = np.column_stack([e[:, 1], -e[:, 0]]) / length[:, None]  # right normal of a CCW ring
    b = np.einsum("ij,ij->i", a, v0)
    return a, b
