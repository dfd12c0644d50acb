"""Small geometric helpers shared by the models, the engine and the steering backends."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wrap_angle"]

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

