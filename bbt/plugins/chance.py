r"""Chance-constraint evaluators: :math:`P(p_k \in \mathcal{O}) < \delta` per time step.

Along a nominal trajectory the robot position at step ``k`` is Gaussian,
:math:`p_k \sim \mathcal{N}(\mu_k, \Sigma_k)` (the 2-D position marginal of the state
distribution), and the planner requires at every step

.. math:: P(p_k \in \mathcal{O}) < \delta,

where :math:`\mathcal{O}` is the collision set of an :class:`~bbt.engine.environment.Environment`
(obstacles and the outside of the bounds).  Two evaluators share one interface,
:class:`ChanceConstraint`:

* :class:`MonteCarloChance` -- the estimator of the BBT paper: a fixed set of standard normal
  samples (common random numbers) is mapped through each step's Cholesky factor and the
  fraction of samples in collision is the estimate.
* :class:`GaussianBoundChance` -- the analytic upper bound of chance-constrained RRT
  (Blackmore et al.; Luders, Kothari & How): per convex obstacle the probability of being
  inside is bounded by that of the least likely face half-plane, and the obstacles' and
  walls' bounds are added (Boole's inequality).

They are registered as the ``chance`` plugins ``monte_carlo`` and ``gaussian_bound``
(:data:`bbt.base.registry.CHANCE`); ``[chance] method = ...`` picks one.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from bbt.base.errors import ParameterError
from bbt.base.params import Param
from bbt.base.protocols import ChanceConstraint
from bbt.engine import kernels as _kernels
from bbt.engine.environment import Environment

__all__ = [
    "ChanceConstraint",
    "GaussianBoundChance",
    "MonteCarloChance",
    "chol2",
]


def _check_delta(delta: float) -> float:
    d = float(delta)
    if not (0.0 < d < 1.0):
        raise ParameterError(f"delta must satisfy 0 < delta < 1, got {delta!r}")
    return d


def _check_inputs(
    means: np.ndarray, covs: np.ndarray, clearance: np.ndarray | None, dim: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Validated ``(S, dim)`` means, ``(S, dim, dim)`` covariances and ``(S,)`` clearances
    (``dim = 3``: position and heading, for a robot with a footprint)."""
    mu = np.asarray(means, dtype=float)
    if mu.ndim == 1:
        mu = mu.reshape(1, -1)
    if mu.ndim != 2 or mu.shape[1] != dim:
        raise ValueError(f"means must have shape (S, {dim}), got {np.shape(means)}")
    sig = np.asarray(covs, dtype=float)
    if sig.ndim == 2:
        sig = sig.reshape(1, dim, dim) if sig.shape == (dim, dim) else sig
    if sig.shape != (mu.shape[0], dim, dim):
        raise ValueError(f"covs must have shape ({mu.shape[0]}, {dim}, {dim}), "
                         f"got {np.shape(covs)}")
    if not (np.isfinite(mu).all() and np.isfinite(sig).all()):
        raise ValueError("means and covs must be finite")
    clr = None
    if clearance is not None:
        clr = np.asarray(clearance, dtype=float).reshape(-1)
        if clr.shape != (mu.shape[0],):
            raise ValueError(
                f"clearance must have shape ({mu.shape[0]},), got {np.shape(clearance)}"
            )
    return mu, sig, clr


def chol2(covs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Closed-form lower Cholesky factor of a stack of 2x2 PSD matrices.

    For :math:`\Sigma = \begin{pmatrix} a & b \\ b & c \end{pmatrix}` (symmetrised),

    .. math:: L = \begin{pmatrix} \sqrt{a} & 0 \\ b/\sqrt{a} & \sqrt{c - b^2/a} \end{pmatrix},

    with the square roots' arguments clipped at 0 and ``b/sqrt(a) := 0`` when ``a = 0`` so
    that singular (and slightly indefinite, from round-off) covariances are handled.

    Parameters
    ----------
    covs : (S, 2, 2) ndarray

    Returns
    -------
    l11, l21, l22 : (S,) ndarrays
        The entries of ``L``.
    """
    a = covs[:, 0, 0]
    b = 0.5 * (covs[:, 0, 1] + covs[:, 1, 0])
    c = covs[:, 1, 1]
    l11 = np.sqrt(np.maximum(a, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        l21 = np.where(l11 > 0, b / l11, 0.0)
    l22 = np.sqrt(np.maximum(c - l21 * l21, 0.0))
    return l11, l21, l22


class MonteCarloChance:
    r"""Monte Carlo chance constraint with common random numbers (the BBT paper's check).

    A fixed sample :math:`z_1, \dots, z_N \sim \mathcal{N}(0, I_2)` is drawn once from
    ``np.random.default_rng(seed).standard_normal((samples, 2))``.  For a step with mean
    :math:`\mu` and covariance :math:`\Sigma = L L^\top` (closed-form Cholesky,
    :func:`chol2`) the estimate is

    .. math:: \hat P = \frac{1}{N} \sum_{i=1}^N \mathbf{1}[\mu + L z_i \in \mathcal{O}].

    Exact skip: with :math:`r = \max_i \|z_i\|`, every sample lies within
    :math:`r \sqrt{\lambda_{\max}(\Sigma)}` of the mean, so a step whose clearance exceeds
    that radius (plus a round-off margin) has :math:`\hat P = 0` without testing any point --
    the result is identical to testing all samples.  The remaining steps are evaluated in a
    single vectorised :meth:`Environment.in_collision` call.  Results are deterministic.

    Parameters
    ----------
    environment : Environment
    delta : float
        Allowed collision probability per step, ``0 < delta < 1``.
    samples : int
        Number of samples ``N >= 1``.
    seed : int
        Seed of the fixed standard normal sample.
    """

    name = "monte_carlo"
    params = (
        Param("samples", "int", None, "Monte Carlo samples per step (resolves "
              "probabilities down to about 1 / samples; Python default 1000)", ge=1,
              derived="max(1000, 10 / delta)"),
        Param("seed", "int", 0, "seed of the fixed (common random number) sample", ge=0),
    )

    #: The most samples the derived default uses (beyond it, use the analytic bound).
    MAX_DERIVED_SAMPLES = 200_000

    @classmethod
    def derive_defaults(cls, scale, context) -> dict:
        """``samples = max(1000, ceil(10 / delta))``: about ten expected hits at the bound."""
        n = min(max(1000, math.ceil(10.0 / scale.delta)), cls.MAX_DERIVED_SAMPLES)
        return {"samples": (n, f"max(1000, 10 / delta) with delta = {scale.delta:g}")}

    @classmethod
    def check_settings(cls, values: dict, scale) -> list[str]:
        """A warning when the sample count cannot resolve ``delta``."""
        n = values.get("samples") or 1000
        if n * scale.delta < 5:
            return [f"chance.samples = {n} resolves probabilities down to about {1 / n:.2g}, "
                    f"too coarse for delta = {scale.delta:g}: use at least "
                    f"{math.ceil(10 / scale.delta)} samples, or chance.method = "
                    "\"gaussian_bound\""]
        return []

    def __init__(
        self, environment: Environment, delta: float, samples: int = 1000, seed: int = 0
    ) -> None:
        self.environment = environment
        self.delta = _check_delta(delta)
        if int(samples) != samples or samples < 1:
            raise ParameterError(f"samples must be an integer >= 1, got {samples!r}")
        self.samples = int(samples)
        self.seed = seed
        #: a robot with a footprint (bbt.engine.footprint): the marginal is (x, y, heading)
        #: and every draw places the footprint
        self.footprint = getattr(environment, "footprint", None)
        #: the workspace dimension (2, or 3 for an Environment3D)
        self.wdim = int(getattr(environment, "dim", 2))
        #: the marginal's size, the dimension of the draws N(0, I_dim): the position, and
        #: the heading for a footprint
        self.dim = self.wdim + (0 if self.footprint is None else 1)
        z = np.random.default_rng(seed).standard_normal((self.samples, self.dim))
        z.setflags(write=False)
        self.z = z
        norms = np.sqrt(np.einsum("ij,ij->i", z, z))
        self.radius = float(norms.max())
        order = np.argsort(norms, kind="stable")
        self._norms = norms[order]
        self.points_tested = 0    # running count of sample points tested for collision
        # The sample sorted by norm: the samples that can collide at a step are a tail of it.
        self._z0 = np.ascontiguousarray(z[order, 0])
        self._z1 = np.ascontiguousarray(z[order, 1])
        self._zs = np.ascontiguousarray(z[order])
        if self.dim == 2 and self.footprint is None:
            _kernels.warm_mc_pairs()

    def __repr__(self) -> str:
        return f"MonteCarloChance(delta={self.delta}, samples={self.samples}, seed={self.seed})"

    def skip_mask(self, covs: np.ndarray, clearance: np.ndarray) -> np.ndarray:
        """(S,) bool: steps that provably have no sample in collision."""
        if self.dim != 2:
            _, lam = _factor_nd(np.asarray(covs, dtype=float))
            return self._skip_nd(lam, np.asarray(clearance, dtype=float))
        l11, l21, l22 = chol2(np.asarray(covs, dtype=float))
        return self._skip(l11, l21, l22, np.asarray(clearance, dtype=float))

    def _skip(self, l11, l21, l22, clearance) -> np.ndarray:
        # lambda_max(L L^T) in closed form, computed from L itself so that the clipping done
        # in chol2 cannot make the bound too small.
        a = l11 * l11
        b = l11 * l21
        c = l21 * l21 + l22 * l22
        lam = 0.5 * (a + c) + np.sqrt((0.5 * (a - c)) ** 2 + b * b)
        reach = self.radius * np.sqrt(lam) * (1.0 + 1e-9)
        return clearance > reach + 4.0 * self.environment.tolerance

    def _tail_start(self, l11, l21, l22, clearance) -> np.ndarray:
        """Index into the norm-sorted sample from which samples can collide: a sample
        ``mu + L z`` can only collide if ``||L z|| >= clearance``, hence
        ``||z|| >= clearance / sqrt(lambda_max)``."""
        a = l11 * l11
        b = l11 * l21
        c = l21 * l21 + l22 * l22
        lam = 0.5 * (a + c) + np.sqrt((0.5 * (a - c)) ** 2 + b * b)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = (clearance - 4.0 * self.environment.tolerance) / (np.sqrt(lam) * (1.0 + 1e-9))
        d = np.where(np.isnan(d), 0.0, d)
        return np.searchsorted(self._norms, d, side="left")

    def _radial_bound(self, l11, l21, l22, clearance) -> np.ndarray:
        """Upper bound on the number of samples in collision (the samples outside the
        radius of :meth:`_tail_start`)."""
        return self.samples - self._tail_start(l11, l21, l22, clearance)

    def probabilities(
        self, means: np.ndarray, covs: np.ndarray, clearance: np.ndarray | None = None,
        decide: bool = False,
    ) -> np.ndarray:
        """Monte Carlo collision probability per step; see the class docstring.

        With ``decide=True`` (used by the planner, which only needs ``< delta``), steps whose
        radial bound on the number of colliding samples already gives an estimate below
        ``delta`` are not tested: they get that bound, an upper bound of the estimate; and
        counting stops at ``ceil(delta N)`` hits, so a step at or above ``delta`` gets
        ``ceil(delta N) / N``, a lower bound of the estimate that is still ``>= delta``.
        Either way ``p < delta`` decides exactly as the full evaluation would.

        Parameters
        ----------
        means : (S, 2) array_like
        covs : (S, 2, 2) array_like
        clearance : (S,) array_like, optional
            Clearance of each mean (:meth:`Environment.clearance`); steps with clearance
            larger than the sample reach are 0 without testing.

        Returns
        -------
        (S,) float ndarray
            Multiples of ``1 / samples``.
        """
        if self.footprint is None and self.dim != 2:
            return self._probabilities_nd(means, covs, clearance, decide)
        mu, sig, clr = _check_inputs(means, covs, clearance, self.dim)
        S = mu.shape[0]
        prob = np.zeros(S)
        if S == 0:
            return prob
        if self.footprint is not None:
            return self._footprint_probabilities(mu, sig, clr, decide, prob)
        l11, l21, l22 = chol2(sig)
        N = self.samples
        if clr is None:
            todo = np.arange(S)
            start = np.zeros(S, dtype=np.intp)
        else:
            todo = np.flatnonzero(~self._skip(l11, l21, l22, clr))
            start = self._tail_start(l11[todo], l21[todo], l22[todo], clr[todo])
            if todo.size and decide:
                sure = N - start < self.delta * N
                prob[todo[sure]] = (N - start[sure]) / N
                todo, start = todo[~sure], start[~sure]
        if todo.size == 0:
            return prob
        # Only the samples of norm >= clearance / sqrt(lambda_max) can collide; they are the
        # tail [start, N) of the norm-sorted sample.  The compiled kernel tests each tail
        # point by point (in planner mode it stops counting at ceil(delta N) hits, which
        # already decides P >= delta); otherwise all tails of all steps are tested in one
        # flat NumPy call.  Points are mu + L z with L lower triangular.
        if decide:
            limit = np.full(todo.size, max(int(np.ceil(self.delta * N)), 1))
        else:
            limit = np.full(todo.size, N + 1)
        res = _kernels.mc_tail_counts(self.environment, mu[todo], l11[todo], l21[todo],
                                      l22[todo], start, limit, self._z0, self._z1)
        if res is not None:
            hits, tested = res
            self.points_tested += int(tested.sum())
            prob[todo] = hits / N
            return prob
        counts = N - start
        total = int(counts.sum())
        self.points_tested += total
        if total == 0:
            return prob
        step = np.repeat(np.arange(todo.size), counts)
        offsets = np.cumsum(counts) - counts
        zi = np.arange(total) - np.repeat(offsets - start, counts)
        z0, z1 = self._z0[zi], self._z1[zi]
        t = todo[step]
        pts = np.empty((total, 2))
        pts[:, 0] = mu[t, 0] + l11[t] * z0
        pts[:, 1] = mu[t, 1] + (l21[t] * z0 + l22[t] * z1)
        hits = self.environment.in_collision(pts)
        prob[todo] = np.minimum(np.bincount(step[hits], minlength=todo.size), limit) / N
        return prob

    def pair_decisions(self, T, skip, pos, covs, clearance):
        """The planner's chance check of a propagated batch without gathering its steps:
        for pair ``i`` (unless ``skip[i]``) the steps ``1..T[i]`` of ``pos[i]``,
        ``covs[i]``, ``clearance[i]`` ((N, Tmax + 1, ...) arrays) evaluated as
        :meth:`probabilities` with ``decide=True`` evaluates them, reduced per pair to
        ``(max_prob, worst_step, violated)``.  None where the fused kernel does not apply
        (a footprint, 3-D, non-convex obstacles, no Numba, non-finite input): the caller
        then gathers the steps for :meth:`probabilities`."""
        if self.footprint is not None or self.dim != 2:
            return None
        res = _kernels.mc_pairs(self.environment, T, skip, pos, covs, clearance, self._norms,
                                self._z0, self._z1, self.radius, self.delta)
        if res is None or not res[4]:
            return None
        best, worst, viol, tested, _ = res
        self.points_tested += int(tested)
        return best, worst, viol

    def _footprint_probabilities(self, mu, sig, clr, decide, prob) -> np.ndarray:
        """The estimate for a robot with a footprint: draw ``mu + L z`` over (x, y, heading)
        with ``L L' = Sigma`` (symmetric square-root factor from the eigendecomposition, so
        singular marginals are fine) and place the footprint at every draw.  The exact skip
        holds as in the point case: the position part ``L[:2] z`` of a draw is at most
        ``||z|| sqrt(lambda_max(Sigma_pos))`` from the mean, and a footprint whose reference
        point is farther than its clearance (already reduced by the circumscribed radius,
        :meth:`FootprintEnvironment.clearance`) from the collision set meets nothing."""
        N = self.samples
        sym = 0.5 * (sig + np.swapaxes(sig, 1, 2))
        w, V = np.linalg.eigh(sym)
        L = V * np.sqrt(np.maximum(w, 0.0))[:, None, :]           # L L' = Sigma
        lam = np.linalg.eigvalsh(sym[:, :2, :2])[:, -1]
        lam, clr = self._footprint_reach(mu, sym, np.maximum(lam, 0.0), clr)
        todo, start = self._tails(lam, clr, decide, prob)
        if todo.size == 0:
            return prob
        limit = max(int(np.ceil(self.delta * N)), 1) if decide else N + 1
        z = self._zs
        from bbt.engine.footprint import mc_counts

        res = mc_counts(self.environment.workspace, self.footprint, mu[todo], L[todo], start,
                        np.full(todo.size, limit), z)
        if res is not None:
            hits, tested = res
            self.points_tested += int(tested.sum())
            prob[todo] = hits / N
            return prob
        counts = N - start
        hits = np.zeros(todo.size, dtype=np.int64)
        # evaluate in blocks of steps so that memory stays bounded
        budget = 1 << 16
        s0 = 0
        while s0 < todo.size:
            s1, tot = s0, 0
            while s1 < todo.size and (s1 == s0 or tot + counts[s1] <= budget):
                tot += int(counts[s1])
                s1 += 1
            c = counts[s0:s1]
            total = int(c.sum())
            if total:
                step = np.repeat(np.arange(s1 - s0), c)
                offsets = np.cumsum(c) - c
                zi = np.arange(total) - np.repeat(offsets - start[s0:s1], c)
                t = todo[s0:s1][step]
                poses = mu[t] + np.einsum("kij,kj->ki", L[t], z[zi])
                hit = self.environment.in_collision(poses)
                hits[s0:s1] = np.bincount(step[hit], minlength=s1 - s0)
                self.points_tested += total
            s0 = s1
        prob[todo] = np.minimum(hits, limit) / N
        return prob

    def _footprint_reach(self, mu, sym, lam, clr):
        """The norm ``||z||`` below which no draw can place the footprint in collision, as
        the ``(lam, clr)`` pair :meth:`_tails` reads (``lam = 1``, ``clr`` the norm plus
        the tolerance), or the inputs unchanged where the compiled geometry cannot serve.

        Two exact bounds, the larger taken.  The reference point moves by at most
        ``||z|| sqrt(lambda_max(Sigma_pos))`` and stays outside the collision set grown by
        the circumscribed radius (the clearance given).  And every point of the footprint
        moves by at most ``||z|| (sqrt(lambda_max(Sigma_pos)) + r_c sqrt(Sigma_hh))``
        (a rotation by ``d`` moves a point at distance ``<= r_c`` from the reference point
        by at most ``r_c |d|``, and the heading offset is at most ``||z|| sqrt(Sigma_hh)``),
        so no draw below ``c_f`` over that rate can hit, ``c_f`` a lower bound of the
        distance from the footprint placed at the mean pose to the collision set
        (:func:`bbt.engine.footprint.pose_clearances`).  Aligned in a doorway the second
        is the tighter by far: the reference point's clearance less ``r_c`` is what the
        first leaves.  Draws below the bound are never tested, which leaves every count
        unchanged."""
        from bbt.engine.footprint import pose_clearances

        if clr is None:
            return lam, clr
        cf = pose_clearances(self.environment.workspace, self.footprint, mu)
        if cf is None:
            return lam, clr
        tol = 4.0 * self.environment.tolerance
        sp = np.sqrt(lam)
        rate = sp + self.footprint.radius * np.sqrt(np.maximum(sym[:, 2, 2], 0.0))

        def ratio(c, r):
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(r > 0, (c - tol) / (r * (1.0 + 1e-9)),
                                np.where(c - tol > 0, np.inf, 0.0))

        reach = np.maximum(np.maximum(ratio(clr, sp), ratio(cf, rate)), 0.0)
        return np.ones_like(lam), reach + tol

    # ------------------------------------------------------------------ d-dimensional path
    def _skip_nd(self, lam: np.ndarray, clearance: np.ndarray) -> np.ndarray:
        reach = self.radius * np.sqrt(lam) * (1.0 + 1e-9)
        return clearance > reach + 4.0 * self.environment.tolerance

    def _tails(self, lam: np.ndarray, clr: np.ndarray | None, decide: bool,
               prob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The steps to test and where their tails start in the norm-sorted draws, given
        each step's ``lambda_max`` (>= 0) of the position block and its clearance: the
        exact skip (:meth:`_skip_nd`), the tail start ``||z|| >= clearance /
        sqrt(lambda_max)``, and with ``decide`` the steps whose whole tail is below
        ``delta N`` get that bound in ``prob`` (as in :meth:`probabilities`)."""
        S, N = lam.shape[0], self.samples
        if clr is None:
            return np.arange(S), np.zeros(S, dtype=np.intp)
        todo = np.flatnonzero(~self._skip_nd(lam, clr))
        with np.errstate(divide="ignore", invalid="ignore"):
            dmin = ((clr[todo] - 4.0 * self.environment.tolerance)
                    / (np.sqrt(lam[todo]) * (1.0 + 1e-9)))
        dmin = np.where(np.isnan(dmin), 0.0, dmin)
        start = np.searchsorted(self._norms, dmin, side="left")
        if todo.size and decide:
            sure = N - start < self.delta * N
            prob[todo[sure]] = (N - start[sure]) / N
            todo, start = todo[~sure], start[~sure]
        return todo, start

    def _probabilities_nd(self, means, covs, clearance, decide: bool) -> np.ndarray:
        """:meth:`probabilities` in ``d != 2`` dimensions: the same estimator, exact skip,
        norm-sorted tails and early decision, with ``mu + L z`` for the lower Cholesky
        factor ``L`` of ``Sigma`` (:func:`_factor_nd`, robust to singular covariances) and
        ``lambda_max`` its largest eigenvalue; points are tested by the compiled kernel
        (:func:`bbt.engine.kernels.mc_tail_counts3`) or in NumPy."""
        mu, sig, clr = _check_inputs(means, covs, clearance, self.dim)
        S = mu.shape[0]
        prob = np.zeros(S)
        if S == 0:
            return prob
        L, lam = _factor_nd(sig)
        N = self.samples
        todo, start = self._tails(lam, clr, decide, prob)
        if todo.size == 0:
            return prob
        limit = max(int(np.ceil(self.delta * N)), 1) if decide else N + 1
        if self.dim == 3:
            reach = self.radius * np.sqrt(lam[todo]) * (1.0 + 1e-9) + 4.0 * \
                self.environment.tolerance
            res = _kernels.mc_tail_counts3(self.environment, mu[todo], L[todo], reach, start,
                                           np.full(todo.size, limit), self._zs)
            if res is not None:
                hits, tested = res
                self.points_tested += int(tested.sum())
                prob[todo] = hits / N
                return prob
        counts = N - start
        # test at most ~2^20 points per call
        ends = np.cumsum(counts)
        groups = np.searchsorted(ends, np.arange(1 << 20, int(ends[-1]), 1 << 20), side="left")
        bounds = [0, *(groups + 1).tolist(), todo.size]
        for g0, g1 in zip(bounds[:-1], bounds[1:], strict=True):
            if g1 <= g0:
                continue
            c = counts[g0:g1]
            total = int(c.sum())
            self.points_tested += total
            if total == 0:
                continue
            step = np.repeat(np.arange(g1 - g0), c)
            offsets = np.cumsum(c) - c
            zi = np.arange(total) - np.repeat(offsets - start[g0:g1], c)
            t = todo[g0:g1][step]
            z = self._zs[zi]
            Lt = L[t]
            acc = Lt[:, :, 0] * z[:, 0, None]     # L z summed in the compiled kernel's order
            for j in range(1, z.shape[1]):
                acc = acc + Lt[:, :, j] * z[:, j, None]
            pts = mu[t] + acc
            hits = self.environment.in_collision(pts)
            prob[todo[g0:g1]] = np.minimum(np.bincount(step[hits], minlength=g1 - g0),
                                           limit) / N
        return prob

    def satisfied(
        self, means: np.ndarray, covs: np.ndarray, clearance: np.ndarray | None = None
    ) -> np.ndarray:
        """(S,) bool: ``probabilities(...) < delta``."""
        return self.probabilities(means, covs, clearance) < self.delta


def _factor_nd(covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For stacked (S, d, d) PSD matrices: the lower Cholesky factor ``L`` (S, d, d) of the
    symmetrised matrix, with pivots clipped at 0 and ``0`` below a zero pivot (as
    :func:`chol2`, which it equals for d = 2), and ``lambda_max(L L')`` (S,), computed from
    ``L`` itself so that the clipping cannot make the skip bound too small.

    A triangular factor, unlike an eigendecomposition, is a continuous function of the
    covariance: the common random numbers then give the same points (and estimates) for
    covariances that agree up to round-off, e.g. an isotropic one, whose eigenvectors are
    arbitrary."""
    sym = 0.5 * (covs + np.swapaxes(covs, -1, -2))
    S, d = sym.shape[0], sym.shape[-1]
    L = np.zeros((S, d, d))
    for j in range(d):
        piv = sym[:, j, j] - np.einsum("sq,sq->s", L[:, j, :j], L[:, j, :j])
        L[:, j, j] = np.sqrt(np.maximum(piv, 0.0))
        for i in range(j + 1, d):
            t = sym[:, i, j] - np.einsum("sq,sq->s", L[:, i, :j], L[:, j, :j])
            with np.errstate(divide="ignore", invalid="ignore"):
                L[:, i, j] = np.where(L[:, j, j] > 0, t / L[:, j, j], 0.0)
    lam = np.linalg.eigvalsh(L @ np.swapaxes(L, -1, -2))[:, -1] if S else np.zeros(0)
    return L, np.maximum(lam, 0.0)


class GaussianBoundChance:
    r"""Analytic Gaussian upper bound on the collision probability (CC-RRT).

    For a convex obstacle :math:`\{p : a_j^\top p \le b_j,\ j = 1..F\}` (unit outward
    normals; the convex hull is used for non-convex obstacles, which is conservative)

    .. math::

        P(p \in \text{obstacle}) \le \min_j P(a_j^\top p \le b_j)
            = \min_j \Phi\!\left(\frac{b_j - a_j^\top \mu}{\sqrt{a_j^\top \Sigma a_j}}\right),

    and each wall region (e.g. :math:`\{p_x \le x_{\min}\}`) has exactly
    :math:`\Phi((b - a^\top \mu)/\sqrt{a^\top \Sigma a})`.  The total is the Boole sum over
    obstacles and walls, clipped to 1.  A zero-variance direction
    (:math:`a^\top \Sigma a = 0`) gives the indicator :math:`\mathbf{1}[a^\top \mu \le b]`.

    Parameters
    ----------
    environment : Environment
    delta : float
        Allowed collision probability per step, ``0 < delta < 1``.

    Notes
    -----
    ``clearance`` is accepted for interface compatibility and ignored: the bound is cheap
    and, unlike the Monte Carlo estimate, never exactly zero.

    For a robot with a polygonal footprint (:class:`bbt.engine.footprint.
    FootprintEnvironment`) the marginal is (x, y, heading) and the bound ignores the heading:
    the environment's half-planes are those of the configuration space of the footprint's
    circumscribed disc about the reference point, so the bound covers every heading and is
    conservative (a long robot in a narrow passage may be rejected here and accepted by
    ``monte_carlo``, which places the footprint exactly).
    """

    name = "gaussian_bound"

    def __init__(self, environment: Environment, delta: float) -> None:
        self.environment = environment
        self.delta = _check_delta(delta)
        #: the marginal's size: 3 (x, y, heading) for a robot with a footprint, whose
        #: heading the bound does not need (it bounds the circumscribed disc); else the
        #: workspace dimension (2, or 3 for an Environment3D)
        self.footprint = getattr(environment, "footprint", None)
        self.wdim = int(getattr(environment, "dim", 2))
        self.dim = self.wdim + (0 if self.footprint is None else 1)
        if self.footprint is not None and not environment.disc_fits:
            raise ParameterError(
                "gaussian_bound bounds a footprint by its circumscribed disc (radius "
                f"{environment.footprint.radius:.3g}), which does not fit inside the bounds: "
                "use chance.method = \"monte_carlo\", which places the footprint exactly")
        groups = list(environment.obstacle_halfplanes) + list(environment.wall_halfplanes)
        self._a = np.concatenate([g[0] for g in groups])  # (F, d)
        self._b = np.concatenate([g[1] for g in groups])  # (F,)
        self._start = np.cumsum([0] + [len(g[1]) for g in groups])[:-1]

    def __repr__(self) -> str:
        return f"GaussianBoundChance(delta={self.delta})"

    def face_probabilities(self, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
        r"""(S, F) matrix of :math:`P(a_j^\top p \le b_j)` over all stacked faces (obstacle
        hulls first, in order, then the four walls)."""
        mu, sig, _ = _check_inputs(means, covs, None, self.dim)
        if self.footprint is not None:
            mu, sig = mu[:, :2], sig[:, :2, :2]
        a, b = self._a, self._b
        d = b[None, :] - mu @ a.T  # (S, F) signed margin b - a.mu
        sym = 0.5 * (sig + np.swapaxes(sig, 1, 2))
        if sym.shape[-1] == 2:
            var = (
                sym[:, 0, 0, None] * a[:, 0] ** 2
                + 2.0 * sym[:, 0, 1, None] * a[:, 0] * a[:, 1]
                + sym[:, 1, 1, None] * a[:, 1] ** 2
            )
        else:
            var = np.einsum("fi,sij,fj->sf", a, sym, a)
        sd = np.sqrt(np.maximum(var, 0.0))
        pos = sd > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            zval = np.where(pos, d / np.where(pos, sd, 1.0), 0.0)
        return np.where(pos, ndtr(zval), (d >= 0).astype(float))

    def probabilities(
        self, means: np.ndarray, covs: np.ndarray, clearance: np.ndarray | None = None,
        decide: bool = False,
    ) -> np.ndarray:
        """Upper bound on the collision probability per step; see the class docstring.
        (``decide`` is accepted for the protocol; the bound is always computed in full.)

        Parameters
        ----------
        means : (S, 2) array_like
        covs : (S, 2, 2) array_like
        clearance : ignored

        Returns
        -------
        (S,) float ndarray in [0, 1]
        """
        mu, sig, _ = _check_inputs(means, covs, clearance, self.dim)
        if mu.shape[0] == 0:
            return np.zeros(0)
        face = self.face_probabilities(mu, sig)
        per_region = np.minimum.reduceat(face, self._start, axis=1)
        return np.minimum(per_region.sum(axis=1), 1.0)

    def satisfied(
        self, means: np.ndarray, covs: np.ndarray, clearance: np.ndarray | None = None
    ) -> np.ndarray:
        """(S,) bool: ``probabilities(...) < delta``."""
        return self.probabilities(means, covs, clearance) < self.delta
