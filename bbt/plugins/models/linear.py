"""Linear time-invariant models ``x+ = A x + B u + G w``, ``y = C x + D(x) v``.

The sensing noise ``D`` depends on where the robot is (information-rich regions); it is
supplied by the environment, not by the model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bbt.base.errors import ModelError
from bbt.base.params import Param

__all__ = ["LinearModel", "double_integrator", "single_integrator"]


@dataclass(frozen=True, eq=False)
class LinearModel:
    """A discrete-time linear time-invariant model.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    G : (n, n_w) array
        Process-noise input, ``w ~ N(0, I)``.
    C : (n_y, n) array
        Measurement matrix.
    dt : float
        Time step in seconds.
    position : tuple of int
        Indices of the two workspace (x, y) coordinates in the state.
    state_names, control_names : tuple of str
    """

    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    C: np.ndarray
    dt: float
    position: tuple[int, int] = (0, 1)
    state_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()
    name: str = "linear"

    is_linear = True
    angle_indices: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        n = self.A.shape[0]
        if self.A.shape != (n, n):
            raise ModelError("A", f"must be square, got shape {self.A.shape}")
        if self.B.ndim != 2 or self.B.shape[0] != n:
            raise ModelError("B", f"must have {n} rows, got shape {self.B.shape}")
        if self.G.ndim != 2 or self.G.shape[0] != n:
            raise ModelError("G", f"must have {n} rows, got shape {self.G.shape}")
        if self.C.ndim != 2 or self.C.shape[1] != n:
            raise ModelError("C", f"must have {n} columns, got shape {self.C.shape}")
        if not self.dt > 0:
            raise ModelError("dt", f"must be positive, got {self.dt}")
        for arr in (self.A, self.B, self.G, self.C):
            arr.setflags(write=False)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def ny(self) -> int:
        return self.C.shape[0]

    def step(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """One step of the dynamics (noise-free when ``w`` is None); batched over rows."""
        x_next = x @ self.A.T + u @ self.B.T
        if w is not None:
            x_next = x_next + w @ self.G.T
        return x_next


def double_integrator(
    dt: float = 0.1, process_std: tuple[float, ...] | None = None, dims: int = 2
) -> LinearModel:
    """The paper's double integrator in ``dims`` = 2 or 3 dimensions.

    2-D: state (px, py, vx, vy), control (ax, ay) (Zheng & Tsiotras, Sec. V-A); 3-D: state
    (x, y, z, vx, vy, vz), control (ax, ay, az).  ``G = sqrt(dt) diag(process_std)`` and
    ``C = I``; ``process_std`` defaults to 0.03 per position and 0.02 per velocity
    (the paper's ``[0.03, 0.03, 0.02, 0.02]`` in 2-D).
    """
    if dims not in (2, 3):
        raise ModelError("dims", f"double_integrator needs dims = 2 or 3, got {dims}")
    d = int(dims)
    if process_std is None:
        process_std = (0.03,) * d + (0.02,) * d
    if len(process_std) != 2 * d:
        raise ModelError("process_std", f"double_integrator needs {2 * d} values, got "
                                        f"{len(process_std)}")
    A = np.eye(2 * d)
    A[:d, d:] = dt * np.eye(d)
    B = np.vstack([dt * dt / 2 * np.eye(d), dt * np.eye(d)])
    G = np.sqrt(dt) * np.diag(np.asarray(process_std, dtype=float))
    names = (("px", "py", "vx", "vy") if d == 2 else ("x", "y", "z", "vx", "vy", "vz"))
    return LinearModel(
        A=A, B=B, G=G, C=np.eye(2 * d), dt=dt, position=tuple(range(d)),
        state_names=names, control_names=("ax", "ay", "az")[:d],
        name="double_integrator",
    )


def single_integrator(
    dt: float = 0.1, process_std: tuple[float, ...] | None = None, dims: int | None = None
) -> LinearModel:
    """A point robot ``x+ = x + u dt`` in ``dims`` dimensions (default: as many as
    ``process_std`` has, else 2); ``process_std`` defaults to 0.03 per dimension.

    ``dims = 3`` is a point in a 3-D workspace (position ``(x0, x1, x2)``); with 2 or more
    than 3 dimensions the workspace position is ``(x0, x1)``."""
    d = dims if dims is not None else (len(process_std) if process_std is not None else 2)
    if d < 2:
        raise ModelError("dims", "single_integrator needs at least 2 dimensions (x, y)")
    if process_std is None:
        process_std = (0.03,) * d
    if len(process_std) != d:
        raise ModelError("process_std", f"single_integrator with {d} dims needs {d} values, "
                                        f"got {len(process_std)}")
    return LinearModel(
        A=np.eye(d), B=dt * np.eye(d), G=np.sqrt(dt) * np.diag(np.asarray(process_std, float)),
        C=np.eye(d), dt=dt, position=(0, 1, 2) if d == 3 else (0, 1),
        state_names=tuple(f"x{i}" for i in range(d)),
        control_names=tuple(f"u{i}" for i in range(d)), name="single_integrator",
    )


_DT = Param("dt", "float", 0.1, "time step in seconds", gt=0)
_STD = "process noise standard deviations per state, per sqrt(second): G = sqrt(dt) diag(.)"
double_integrator.params = (
    _DT, Param("process_std", "vector", None, _STD, ge=0,
               derived="0.03 per position, 0.02 per velocity ([0.03, 0.03, 0.02, 0.02] "
                       "in 2-D)"),
    Param("dims", "int", 2, "workspace dimensions: 2 (px, py, vx, vy) or 3 (x, y, z, vx, "
          "vy, vz)", ge=2, le=3))
single_integrator.params = (
    _DT, Param("process_std", "vector", None, _STD, ge=0, derived="0.03 per dimension"),
    Param("dims", "int", None, "number of dimensions", ge=2,
          derived="the length of process_std, else 2"))
