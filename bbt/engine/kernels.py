"""Compiled inner loops (Numba), each with a NumPy twin that is the reference, chosen by
name: ``kernels.use("numpy")`` (a context manager) or ``BBT_NUMBA=0`` selects the NumPy
twins, ``"numba"`` (the default when Numba is installed) the compiled kernels.

The planner's hot loops are small fixed-size linear algebra and point tests repeated
millions of times; NumPy spends most of that time in per-call overhead and temporaries.
The kernels here compute exactly the same floating-point operations in the same order as
their NumPy counterparts (no ``fastmath``), so results agree bit for bit; the tests compare
them.  ``BBT_NUMBA=0`` in the environment (or a missing ``numba``) selects the NumPy code.
Kernels are compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import contextlib
import os

import numpy as np

from bbt.engine import _lanes

__all__ = ["ENABLED", "BACKENDS", "append_pass", "append_pass_available", "box_clearance",
           "mc_tail_counts", "pairwise_relations", "polylines_hit_boxes",
           "propagate_time_invariant", "propagate_time_varying", "selected", "tv_lqr_gains",
           "use", "warm_up"]


def _numba_wanted() -> bool:
    return os.environ.get("BBT_NUMBA", "1").strip().lower() not in ("0", "false", "no", "off")


try:  # pragma: no cover - exercised through ENABLED
    if not _numba_wanted():
        raise ImportError("disabled by BBT_NUMBA")
    import numba

    ENABLED = True
except ImportError:  # pragma: no cover - the NumPy path is tested with BBT_NUMBA=0 too
    numba = None
    ENABLED = False


#: The kernel backends by name: the compiled kernels and their NumPy twins.
BACKENDS = ("numba", "numpy")
_selected = "numba" if ENABLED else "numpy"


def selected() -> str:
    """The kernel backend in use, ``"numba"`` or ``"numpy"``."""
    return _selected


@contextlib.contextmanager
def use(name: str):
    """Run a block with the kernel backend ``name`` (``"numba"`` needs Numba installed).

    Every compiled kernel below returns ``None`` while ``"numpy"`` is selected, and its
    caller then runs the NumPy twin, so both paths can be timed in one process (the
    benchmarks) without replacing any function.
    """
    global _selected
    if name not in BACKENDS:
        from bbt.base.errors import ParameterError

        raise ParameterError(f"kernels: unknown backend {name!r} (available: "
                             f"{', '.join(BACKENDS)})")
    if name == "numba" and not ENABLED:
        from bbt.base.errors import ParameterError

        raise ParameterError("kernels: numba is not available (not installed or BBT_NUMBA=0)")
    previous, _selected = _selected, name
    try:
        yield
    finally:
        _selected = previous


def _off() -> bool:
    return _selected != "numba"


def _njit(fn):
    if numba is None:
        return None
    return numba.njit(cache=True, nogil=True)(fn)


def _point_hits(x, y, xmin, xmax, ymin, ymax, boxes, gen_bbox, gen_start, gen_a, gen_b,
                tol):  # pragma: no cover - compiled
    """One point of :meth:`bbt.engine.environment.Environment.in_collision` for box and
    convex obstacles, as an integer (1 for a collision): outside or on the bounds, inside or
    on a box, or within ``tol`` inside every face of a convex obstacle.  Computed without
    branches: the comparisons combined with ``&`` and ``|`` instead of ``and``, ``or`` and early
    returns, so that the caller's loop over points has no data-dependent jumps (the
    branchy form mispredicts on most points of a tail and cost ~90 ns a point)."""
    hit = 1 - int((x > xmin) & (x < xmax) & (y > ymin) & (y < ymax))
    for j in range(boxes.shape[0]):
        hit |= int((x >= boxes[j, 0]) & (x <= boxes[j, 2]) & (y >= boxes[j, 1])
                   & (y <= boxes[j, 3]))
    for g in range(gen_bbox.shape[0]):
        inside = int((x >= gen_bbox[g, 0]) & (x <= gen_bbox[g, 2]) & (y >= gen_bbox[g, 1])
                     & (y <= gen_bbox[g, 3]))
        for f in range(gen_start[g], gen_start[g + 1]):
            inside &= 1 - int(x * gen_a[f, 0] + y * gen_a[f, 1] - gen_b[f] > tol)
        hit |= inside
    return hit


_point_hits_jit = None if numba is None else numba.njit(inline="always")(_point_hits)

#: Points per block of :func:`_tail_hits` (the count is tested against its limit per block).
_TAIL_BLOCK = 32


def _tail_hits(m0, m1, a, b, c, lo, lim, z0, z1, xmin, xmax, ymin, ymax, boxes, gen_bbox,
               gen_start, gen_a, gen_b, tol):  # pragma: no cover - compiled
    """How many of the points ``(m0 + a z0[i], m1 + (b z0[i] + c z1[i]))``, ``i = lo..N-1``,
    collide, counting up to ``lim``, and how many points were tested: exactly what a loop
    over ``i`` that stops at the ``lim``-th hit returns.  The points are counted in blocks
    of :data:`_TAIL_BLOCK` by the branch-free :func:`_point_hits`; only the block in which
    the count reaches ``lim`` is gone through again one point at a time, to find the point
    where that loop would have stopped."""
    N = z0.shape[0]
    cnt = 0
    s = lo
    while s < N:
        e = min(s + _TAIL_BLOCK, N)
        h = 0
        for i in range(s, e):
            h += _point_hits_jit(m0 + a * z0[i], m1 + (b * z0[i] + c * z1[i]), xmin, xmax,
                                 ymin, ymax, boxes, gen_bbox, gen_start, gen_a, gen_b, tol)
        if cnt + h >= lim:
            for i in range(s, e):
                if _point_hits_jit(m0 + a * z0[i], m1 + (b * z0[i] + c * z1[i]), xmin, xmax,
                                   ymin, ymax, boxes, gen_bbox, gen_start, gen_a, gen_b,
                                   tol):
                    cnt += 1
                    if cnt >= lim:
                        return cnt, i + 1 - lo
        cnt += h
        s = e
    return cnt, N - lo


_tail_hits_jit = None if numba is None else numba.njit(inline="always")(_tail_hits)


def _mc_tail_counts(mu0, mu1, l11, l21, l22, start, limit, z0, z1, xmin, xmax, ymin, ymax,
                    boxes, gen_bbox, gen_start, gen_a, gen_b, tol):  # pragma: no cover
    """Per step ``s``: how many of the samples ``z[start[s]:]`` put ``mu + L z`` in collision,
    counting up to ``limit`` (the count stops there); and how many points were tested.  Collision is
    :meth:`bbt.engine.environment.Environment.in_collision` for box and convex obstacles: outside
    or on the bounds, inside or on a box, or within ``tol`` inside every face of a convex
    obstacle."""
    S = mu0.shape[0]
    out = np.zeros(S, dtype=np.int64)
    tested = np.zeros(S, dtype=np.int64)
    for s in range(S):
        out[s], tested[s] = _tail_hits_jit(mu0[s], mu1[s], l11[s], l21[s], l22[s], start[s],
                                           limit[s], z0, z1, xmin, xmax, ymin, ymax, boxes,
                                           gen_bbox, gen_start, gen_a, gen_b, tol)
    return out, tested


_mc_tail_counts_jit = _njit(_mc_tail_counts)


def _boxes(env) -> np.ndarray:
    """The environment's box obstacles as a contiguous (B, 4) array (cached on ``env``)."""
    boxes = getattr(env, "_kernel_boxes", None)
    if boxes is None:
        boxes = np.ascontiguousarray(env._obs_bbox[env._box_idx], dtype=float).reshape(-1, 4)
        env._kernel_boxes = boxes
    return boxes


def mc_tail_counts(env, mu, l11, l21, l22, start, limit, z0, z1):
    """Compiled Monte Carlo ``(hit counts, points tested)`` per step, or None when the kernel
    cannot serve ``env`` (Numba unavailable, or non-convex obstacles, which need shapely)."""
    if _off() or _mc_tail_counts_jit is None or env._ncv_idx.size:
        return None
    geo = getattr(env, "_kernel_geometry", None)
    if geo is None:
        boxes = _boxes(env)
        if env._gen_idx.size:
            gen_bbox = np.ascontiguousarray(env._obs_bbox[env._gen_idx])
            gen_start = np.asarray(env._gen_start, dtype=np.int64)
            gen_a = np.ascontiguousarray(env._gen_a, dtype=float)
            gen_b = np.ascontiguousarray(env._gen_b, dtype=float)
        else:
            gen_bbox = np.zeros((0, 4))
            gen_start = np.zeros(1, dtype=np.int64)
            gen_a = np.zeros((0, 2))
            gen_b = np.zeros(0)
        geo = (float(env._xmin), float(env._xmax), float(env._ymin), float(env._ymax),
               boxes, gen_bbox, gen_start, gen_a, gen_b, float(env.tolerance))
        env._kernel_geometry = geo
    return _mc_tail_counts_jit(
        np.ascontiguousarray(mu[:, 0]), np.ascontiguousarray(mu[:, 1]),
        np.ascontiguousarray(l11), np.ascontiguousarray(l21), np.ascontiguousarray(l22),
        np.asarray(start, dtype=np.int64), np.asarray(limit, dtype=np.int64), z0, z1, *geo)


def _mc_geometry(env):
    """The environment as the Monte Carlo kernels read it (cached on ``env``), or None for
    non-convex obstacles."""
    if env._ncv_idx.size:
        return None
    geo = getattr(env, "_kernel_geometry", None)
    if geo is None:
        mc_tail_counts(env, np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0),
                       np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(1), np.zeros(1))
        geo = env._kernel_geometry
    return geo


def _mc_step(m0, m1, c00, c01, c10, c11, clr, norms, z0, z1, radius, tol4, delta, decide,
             lim, xmin, xmax, ymin, ymax, boxes, gen_bbox, gen_start, gen_a,
             gen_b, tol):  # pragma: no cover - compiled
    """:meth:`bbt.plugins.chance.MonteCarloChance.probabilities` of one step of a 2-D point
    robot with its clearance, fused: the closed-form Cholesky factor (:func:`~bbt.plugins.
    chance.chol2`), the exact skip by the clearance, the start of the norm-sorted tail that
    can collide, the radial bound (with ``decide``) and the count of the tail's hits (up to
    ``lim``), with the same floating-point operations in the same order as the NumPy twin.
    Returns ``(probability, points tested)`` for the mean ``(m0, m1)``, the covariance
    ``[[c00, c01], [c10, c11]]`` and the clearance ``clr``."""
    N = z0.shape[0]
    a = c00
    b = 0.5 * (c01 + c10)
    c = c11
    l11 = np.sqrt(a if a > 0.0 else 0.0)
    l21 = b / l11 if l11 > 0 else 0.0
    r = c - l21 * l21
    l22 = np.sqrt(r if r > 0.0 else 0.0)
    a2 = l11 * l11
    b2 = l11 * l21
    c2 = l21 * l21 + l22 * l22
    h = 0.5 * (a2 - c2)
    lam = 0.5 * (a2 + c2) + np.sqrt(h * h + b2 * b2)
    sq = np.sqrt(lam)
    reach = radius * sq * (1.0 + 1e-9)
    if clr > reach + tol4:
        return 0.0, 0                                   # no sample can collide
    num = clr - tol4
    den = sq * (1.0 + 1e-9)
    if den != 0.0:
        d = num / den
    elif num > 0.0:
        d = np.inf
    elif num < 0.0:
        d = -np.inf
    else:
        d = 0.0                                         # 0 / 0: NaN, taken as 0
    lo, hi = 0, N                                       # searchsorted(norms, d, "left")
    while lo < hi:
        mid = (lo + hi) // 2
        if norms[mid] < d:
            lo = mid + 1
        else:
            hi = mid
    if decide and N - lo < delta * N:
        return (N - lo) / N, 0                          # the radial bound decides
    cnt, tested = _tail_hits_jit(m0, m1, l11, l21, l22, lo, lim, z0, z1, xmin, xmax, ymin,
                                 ymax, boxes, gen_bbox, gen_start, gen_a, gen_b, tol)
    return cnt / N, tested


# inlined into its callers: most steps end at the skip test, where a call would cost more
# than the step
_mc_step_jit = (None if numba is None
                else numba.njit(cache=True, nogil=True, inline="always")(_mc_step))


def _mc_limit(N, delta, decide):  # pragma: no cover - compiled
    if decide:
        return max(int(np.ceil(delta * N)), 1)
    return N + 1


_mc_limit_jit = _njit(_mc_limit)


def _mc_pairs(T, skip, pos, cov, clr, norms, z0, z1, radius, tol4, delta, xmin, xmax, ymin,
              ymax, boxes, gen_bbox, gen_start, gen_a, gen_b, tol):  # pragma: no cover
    """The chance constraint of a propagated batch read in place: for pair ``i`` (unless
    ``skip[i]``) the steps ``k = 1..T[i]`` of ``pos[i, k]``, ``cov[i, k]``, ``clr[i, k]``
    as :func:`_mc_step` with ``decide`` evaluates them; per pair the largest probability,
    its first step (0 when all are 0) and whether a step reaches ``delta``, as
    ``probs.max(1)``, ``probs.argmax(1)`` and ``(probs >= delta).any(1)`` of the step
    probabilities (0 outside ``1..T[i]``).  Also the points tested and whether every
    mean and covariance was finite (else the results are not to be used).  The steps of a
    pair after its first violating step are not evaluated: with ``decide`` a step's count
    stops at ``lim = max(ceil(delta N), 1)`` hits, so a violating step reports exactly
    ``lim / N`` and every other step less (a count below ``lim`` is below ``delta N``),
    and the three results are those of evaluating every step."""
    N = T.shape[0]
    best = np.zeros(N)
    worst = np.zeros(N, dtype=np.int64)
    viol = np.zeros(N, dtype=np.bool_)
    tested = 0
    finite = True
    lim = _mc_limit_jit(z0.shape[0], delta, True)
    for i in range(N):
        if skip[i]:
            continue
        for k in range(1, T[i] + 1):
            m0, m1 = pos[i, k, 0], pos[i, k, 1]
            c00, c01, c10, c11 = cov[i, k, 0, 0], cov[i, k, 0, 1], cov[i, k, 1, 0], cov[i, k, 1, 1]
            if not (np.isfinite(m0) and np.isfinite(m1) and np.isfinite(c00)
                    and np.isfinite(c01) and np.isfinite(c10) and np.isfinite(c11)):
                finite = False
                continue
            if viol[i]:
                # decided: a step that reaches delta has the capped probability lim / N,
                # the largest any step can report, so no later step changes the maximum,
                # its first step or the violation (only the finiteness is still checked)
                continue
            p, t = _mc_step_jit(m0, m1, c00, c01, c10, c11, clr[i, k], norms, z0, z1,
                                radius, tol4, delta, True, lim, xmin, xmax, ymin, ymax,
                                boxes, gen_bbox, gen_start, gen_a, gen_b, tol)
            tested += t
            if p > best[i]:
                best[i] = p
                worst[i] = k
            if p >= delta:
                viol[i] = True
    return best, worst, viol, tested, finite


_mc_pairs_jit = _njit(_mc_pairs)
_mc_pairs_warm = False


def mc_pairs(env, T, skip, pos, cov, clr, norms, z0, z1, radius, delta):
    """Compiled :func:`_mc_pairs` (``(max_prob, worst_step, violated, points tested,
    finite)``), or None when the kernel cannot serve ``env``."""
    if _off() or _mc_pairs_jit is None:
        return None
    geo = _mc_geometry(env)
    if geo is None:
        return None
    return _mc_pairs_jit(np.asarray(T, dtype=np.int64), np.asarray(skip, dtype=np.bool_),
                         np.ascontiguousarray(pos, dtype=float),
                         np.ascontiguousarray(cov, dtype=float),
                         np.ascontiguousarray(clr, dtype=float), norms, z0, z1,
                         float(radius), 4.0 * float(env.tolerance), float(delta), *geo)


def warm_mc_pairs() -> None:
    """Load :func:`_mc_pairs` once (the Monte Carlo evaluator calls this when it is made,
    before any planner's clock runs)."""
    global _mc_pairs_warm
    if _mc_pairs_warm or _mc_pairs_jit is None or not ENABLED:
        return
    _mc_pairs_warm = True
    z = np.zeros(1)
    box = np.array([[0.0, 0.0, 1.0, 1.0]])
    _mc_pairs_jit(np.ones(1, np.int64), np.zeros(1, np.bool_), np.zeros((1, 2, 2)),
                  np.broadcast_to(np.eye(2), (1, 2, 2, 2)).copy(), np.ones((1, 2)), z, z, z,
                  1.0, 0.0, 0.5, -1.0, 2.0, -1.0, 2.0, box, np.zeros((0, 4)),
                  np.zeros(1, np.int64), np.zeros((0, 2)), np.zeros(0), 0.0)


def _congruence(X, S, add, tmp, out, n):  # pragma: no cover - compiled
    """``out = X S X' + add`` for symmetric ``S`` and ``add`` (n x n): ``tmp = X S``, then
    the upper triangle of ``tmp X' + add``, mirrored."""
    for a in range(n):
        for b in range(n):
            s = 0.0
            for q in range(n):
                s += X[a, q] * S[q, b]
            tmp[a, b] = s
    for a in range(n):
        for b in range(a, n):
            s = 0.0
            for q in range(n):
                s += tmp[a, q] * X[b, q]
            out[a, b] = s + add[a, b]
            out[b, a] = out[a, b]


_congruence_jit = None if numba is None else numba.njit(inline="always")(_congruence)


def _lam_max3(S):  # pragma: no cover - compiled (and called by the NumPy path)
    """Largest eigenvalue of a symmetric 3x3 matrix (symmetrised), in closed form (the
    trigonometric solution of the characteristic cubic, Smith 1961)."""
    a00, a11, a22 = S[0, 0], S[1, 1], S[2, 2]
    a01 = 0.5 * (S[0, 1] + S[1, 0])
    a02 = 0.5 * (S[0, 2] + S[2, 0])
    a12 = 0.5 * (S[1, 2] + S[2, 1])
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    if not (p2 > 0.0):
        return q
    p = np.sqrt(p2 / 6.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
           + a02 * (a01 * a12 - b11 * a02))
    r = det / (2.0 * p * p * p)
    r = min(max(r, -1.0), 1.0)
    return q + 2.0 * p * np.cos(np.arccos(r) / 3.0)


_lam_max3_jit = None if numba is None else numba.njit(inline="always")(_lam_max3)


def _propagate_core(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                    A, Acl, GG, KRK, eidx, n, d, tv, dpos):  # pragma: no cover - compiled
    """The covariance recursion of :func:`bbt.engine.propagation.propagate_batch` for
    ``A``, ``Acl = A + B K``, ``G G'``, ``K'RK`` given as ``(E, T, n, n)`` stacks (``tv``:
    per edge and step; pair ``i`` runs along edge ``eidx[i]``) or ``(1, 1, n, n)``
    (constant), and ``C = I``, pair by pair:

        Pm  = A P~ A' + G G'                        (prior error covariance)
        S   = Pm + v I,  P~+ = sym(v S^-1 Pm)       (Kalman update, S^-1 by Cholesky)
        P^+ = sym(Acl P^ Acl' + Pm - P~+)           (estimated-state covariance)

    with the sensing variance ``v`` of the step (or ``out_var`` where the conservative
    sensing model does not trust the region), the feedback cost ``tr(K'RK P^)`` per step,
    and the position block of ``P = P^ + P~`` at every step: ``marg`` holds its ``d`` state
    indices (2, or 3 in a 3-D workspace; ``lambda_max`` of the 3x3 block by
    :func:`_lam_max3`, the NumPy path's formula).  A non-positive Cholesky pivot
    makes the pair's results NaN (the caller rejects non-finite pairs)."""
    N = P0.shape[0]
    Tmax = noise_var.shape[1] - 1
    P_end = np.empty((N, n, n))
    Pt_end = np.empty((N, n, n))
    fb = np.zeros(N)
    pcov = np.zeros((N, Tmax + 1, d, d))
    Sm = np.empty((3, 3))
    p0, p1 = marg[0], marg[1]
    Pt = np.empty((n, n))
    Ph = np.empty((n, n))
    tmp = np.empty((n, n))
    Pm = np.empty((n, n))
    M = np.empty((n, n))
    L = np.empty((n, n))
    X = np.empty((n, n))
    zero = np.zeros((n, n))
    for i in range(N):
        for a in range(n):
            for b in range(n):
                Pt[a, b] = Pt0[i, a, b]
                Ph[a, b] = P0[i, a, b] - Pt0[i, a, b]
        failed = False
        for k in range(T[i]):
            if tv:
                j = eidx[i]
                Ak, Aclk, GGk, KRKk = A[j, k], Acl[j, k], GG[j, k], KRK[j, k]
            else:
                Ak, Aclk, GGk, KRKk = A[0, 0], Acl[0, 0], GG[0, 0], KRK[0, 0]
            c = 0.0
            for a in range(n):
                for b in range(n):
                    c += Ph[a, b] * KRKk[b, a]
            fb[i] += c
            _congruence_jit(Ak, Pt, GGk, tmp, Pm, n)        # Pm = A P~ A' + G G'
            _congruence_jit(Aclk, Ph, zero, tmp, M, n)      # M = Acl P^ Acl'
            var = noise_var[i, k + 1]
            if use_margin:
                if dpos == 2:
                    sa = M[p0, p0] + Pm[p0, p0]
                    sc = M[p1, p1] + Pm[p1, p1]
                    sb = 0.5 * ((M[p0, p1] + Pm[p0, p1]) + (M[p1, p0] + Pm[p1, p0]))
                    lam = 0.5 * (sa + sc) + np.sqrt((0.5 * (sa - sc)) ** 2 + sb * sb)
                else:
                    for a in range(3):
                        for b in range(3):
                            Sm[a, b] = M[marg[a], marg[b]] + Pm[marg[a], marg[b]]
                    lam = _lam_max3_jit(Sm)
                if not (depth[i, k + 1] >= margin_sigma * np.sqrt(lam)):
                    var = out_var[i]
            # Cholesky of S = Pm + var I (lower L)
            for a in range(n):
                for b in range(a + 1):
                    s = Pm[a, b] + (var if a == b else 0.0)
                    for q in range(b):
                        s -= L[a, q] * L[b, q]
                    if a == b:
                        if not (s > 0.0):
                            failed = True
                            break
                        L[a, a] = np.sqrt(s)
                    else:
                        L[a, b] = s / L[b, b]
                if failed:
                    break
            if failed:
                break
            # X = S^-1 Pm: forward then backward substitution, column by column
            for col in range(n):
                for a in range(n):
                    s = Pm[a, col]
                    for q in range(a):
                        s -= L[a, q] * X[q, col]
                    X[a, col] = s / L[a, a]
                for a in range(n - 1, -1, -1):
                    s = X[a, col]
                    for q in range(a + 1, n):
                        s -= L[q, a] * X[q, col]
                    X[a, col] = s / L[a, a]
            for a in range(n):
                for b in range(n):
                    tmp[a, b] = 0.5 * (var * X[a, b] + var * X[b, a])   # P~+
            for a in range(n):
                for b in range(n):
                    Pt[a, b] = tmp[a, b]
            for a in range(n):
                for b in range(n):
                    tmp[a, b] = M[a, b] + (Pm[a, b] - Pt[a, b])
            for a in range(n):
                for b in range(n):
                    Ph[a, b] = 0.5 * (tmp[a, b] + tmp[b, a])
            for a in range(d):
                for b in range(d):
                    pcov[i, k + 1, a, b] = Ph[marg[a], marg[b]] + Pt[marg[a], marg[b]]
        for a in range(n):
            for b in range(n):
                if failed:
                    P_end[i, a, b] = np.nan
                    Pt_end[i, a, b] = np.nan
                else:
                    P_end[i, a, b] = Ph[a, b] + Pt[a, b]
                    Pt_end[i, a, b] = Pt[a, b]
    return P_end, Pt_end, fb, pcov


_propagate_core_jit = (None if numba is None
                       else numba.njit(inline="always")(_propagate_core))


def _propagate_ti(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                  A, Acl, GG, KRK, eidx):  # pragma: no cover - compiled
    """:func:`_propagate_core` for any state dimension (planar position)."""
    return _propagate_core_jit(P0, Pt0, T, noise_var, depth, out_var, margin_sigma,
                               use_margin, marg, A, Acl, GG, KRK, eidx, P0.shape[1], 2, False, 2)


def _propagate_ti4(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                   A, Acl, GG, KRK, eidx):  # pragma: no cover - compiled
    """:func:`_propagate_core` compiled for n = 4 (the double integrator): the constant
    loop bounds let LLVM unroll the 4x4 products, ~2.7x the generic kernel, same results."""
    return _propagate_core_jit(P0, Pt0, T, noise_var, depth, out_var, margin_sigma,
                               use_margin, marg, A, Acl, GG, KRK, eidx, 4, 2, False, 2)


def _propagate_tv(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                  A, Acl, GG, KRK, eidx):  # pragma: no cover - compiled
    """:func:`_propagate_core` with per-pair, per-step matrices (time-varying gains and
    linearisations: Dubins, symbolic models)."""
    return _propagate_core_jit(P0, Pt0, T, noise_var, depth, out_var, margin_sigma,
                               use_margin, marg, A, Acl, GG, KRK, eidx, P0.shape[1], 2, True, 2)


def _propagate_tv3(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                   A, Acl, GG, KRK, eidx):  # pragma: no cover - compiled
    """:func:`_propagate_tv` compiled for n = 3 (Dubins, unicycles): constant loop bounds,
    as :func:`_propagate_ti4`; the same operations in the same order, so the same results."""
    return _propagate_core_jit(P0, Pt0, T, noise_var, depth, out_var, margin_sigma,
                               use_margin, marg, A, Acl, GG, KRK, eidx, 3, 2, True, 2)


def _propagate_tv4(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                   A, Acl, GG, KRK, eidx):  # pragma: no cover - compiled
    """:func:`_propagate_tv` compiled for n = 4 (cars with a speed state)."""
    return _propagate_core_jit(P0, Pt0, T, noise_var, depth, out_var, margin_sigma,
                               use_margin, marg, A, Acl, GG, KRK, eidx, 4, 2, True, 2)


_propagate_ti_jit = _njit(_propagate_ti)
_propagate_ti4_jit = _njit(_propagate_ti4)
_propagate_tv_jit = _njit(_propagate_tv)
_propagate_tv_by_n = {3: _njit(_propagate_tv3), 4: _njit(_propagate_tv4)}
# The generated lane-parallel recursions by state dimension.  ``error_model="numpy"``
# (division by zero gives inf instead of raising) lets LLVM vectorise their divisions; the
# scalar kernel never divides by zero either (its pivots are checked positive first).
_lanes_jit = ({} if numba is None else
              {n: numba.njit(cache=True, nogil=True, error_model="numpy")(
                  getattr(_lanes, f"lanes{n}")) for n in _lanes.DIMENSIONS})


def _run_args(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, pos, A, Acl, GG, KRK,
              eidx=None):
    """The arguments of a compiled recursion as contiguous float arrays (``depth = None``:
    no margin; ``eidx = None``: pair ``i`` uses row ``i`` of the matrix stacks)."""
    N = P0.shape[0]
    eidx = np.arange(N) if eidx is None else eidx
    use_margin = depth is not None
    if depth is None:
        depth = np.zeros((N, noise_var.shape[1]))
        out_var = np.zeros(N)
    return (
        np.ascontiguousarray(P0, dtype=float), np.ascontiguousarray(Pt0, dtype=float),
        np.asarray(T, dtype=np.int64), np.ascontiguousarray(noise_var, dtype=float),
        np.ascontiguousarray(depth, dtype=float),
        np.ascontiguousarray(out_var, dtype=float).reshape(N), float(margin_sigma),
        bool(use_margin), np.asarray(pos[:2], dtype=np.int64),
        np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(Acl, dtype=float),
        np.ascontiguousarray(GG, dtype=float), np.ascontiguousarray(KRK, dtype=float),
        np.ascontiguousarray(eidx, dtype=np.int64))


def _run_propagate(kernel, P0, Pt0, T, noise_var, depth, out_var, margin_sigma, pos,
                   A, Acl, GG, KRK, eidx=None):
    """Call a compiled recursion with its arguments from :func:`_run_args`."""
    return kernel(*_run_args(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, pos,
                             A, Acl, GG, KRK, eidx))


def _lanes_usable(P0, Pt0, pos, n: int) -> bool:
    """Whether the generated lane kernel (:mod:`bbt.engine._lanes`) computes exactly what
    :func:`_propagate_core` does: a kernel for ``n``, the position at state entries
    ``_lanes.MARG``, and exactly symmetric starts (the lanes keep lower triangles)."""
    return (n in _lanes_jit and tuple(int(p) for p in pos[:2]) == _lanes.MARG
            and np.array_equal(P0, np.swapaxes(P0, 1, 2))
            and np.array_equal(Pt0, np.swapaxes(Pt0, 1, 2)))


#: The compiled constant-gain recursions by name (``propagate_time_invariant(kernel=)``).
TI_KERNELS = ("lanes", "scalar")


def propagate_time_invariant(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, pos,
                             A, Acl, GG, KRK, kernel: str = "lanes"):
    """Compiled recursion with constant ``(n, n)`` matrices, or None without Numba.

    ``kernel="lanes"`` (the default) runs the generated lane-parallel kernel
    (:mod:`bbt.engine.lanes_gen`: ``_lanes.WIDTH`` pairs per SIMD block, bit for bit the
    scalar kernel's results) where it applies (:func:`_lanes_usable`) and the scalar
    kernel (:func:`_propagate_ti`, :func:`_propagate_ti4`) elsewhere; ``"scalar"`` always
    runs the scalar kernel (the benchmarks compare the two)."""
    if kernel not in TI_KERNELS:
        from bbt.base.errors import ParameterError

        raise ParameterError(f"kernels: unknown recursion kernel {kernel!r} (available: "
                             f"{', '.join(TI_KERNELS)})")
    if _off() or _propagate_ti_jit is None:
        return None
    n = P0.shape[1]
    if kernel == "lanes" and _lanes_usable(P0, Pt0, pos, n):
        run = _lanes_jit[n]
    else:
        run = _propagate_ti4_jit if n == 4 else _propagate_ti_jit
    A, Acl, GG, KRK = (np.asarray(X, dtype=float).reshape(1, 1, n, n)
                       for X in (A, Acl, GG, KRK))
    return _run_propagate(run, P0, Pt0, T, noise_var, depth, out_var, margin_sigma, pos,
                          A, Acl, GG, KRK)


def propagate_time_varying(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, pos,
                           A, Acl, GG, KRK, eidx=None):
    """Compiled recursion with ``(E, Tmax, n, n)`` per-step matrices of ``E`` edges, pair
    ``i`` along edge ``eidx[i]`` (default ``i``; see :func:`_propagate_tv`), or None
    without Numba."""
    if _off() or _propagate_tv_jit is None:
        return None
    run = _propagate_tv_by_n.get(P0.shape[1]) or _propagate_tv_jit
    return _run_propagate(run, P0, Pt0, T, noise_var, depth, out_var,
                          margin_sigma, pos, A, Acl, GG, KRK, eidx)


def _shifted_pd(D, sign, shift, L):  # pragma: no cover - compiled
    """Whether ``sign * D + shift * I`` is positive definite: a Cholesky factorisation in
    ``L`` succeeds with positive pivots.  For ``shift > 0`` this decides
    ``lambda_min(sign * D) > -shift``, which differs from the eigenvalue test
    ``>= -shift`` only on the boundary itself (within round-off of it)."""
    n = D.shape[0]
    for a in range(n):
        for b in range(a + 1):
            v = sign * D[a, b] + (shift if a == b else 0.0)
            for q in range(b):
                v -= L[a, q] * L[b, q]
            if a == b:
                if not (v > 0.0):
                    return False
                L[a, a] = np.sqrt(v)
            else:
                L[a, b] = v / L[b, b]
    return True


_shifted_pd_jit = _njit(_shifted_pd)


def _pairwise_relations(c, P, Pt, ia, cb, Pb, Ptb, ib, epsilon, tol, ctol):  # pragma: no cover
    """Compiled twin of :func:`bbt.engine.belief.pairwise_relations` for the pairs
    ``(a, b) = (node ia[p] of (c, P, Pt), node ib[p] of (cb, Pb, Ptb))``, indexed so that
    nothing is gathered: the same cost, diagonal and slack tests; the Loewner tests
    ``lambda_min(D) >= -slack`` and ``lambda_max(D) <= slack`` by Cholesky factorisations of
    ``D + slack I`` and ``slack I - D`` (see :func:`_shifted_pd`) instead of eigenvalues."""
    K = ia.shape[0]
    n = P.shape[1]
    theirs = np.zeros(K, dtype=np.bool_)
    ours = np.zeros(K, dtype=np.bool_)
    DP = np.empty((n, n))
    DT = np.empty((n, n))
    L = np.empty((n, n))
    for p in range(K):
        u = ia[p]
        w = ib[p]
        th = cb[w] <= c[u] + tol * max(abs(c[u]), 1.0)
        ou = c[u] <= cb[w] + tol * max(abs(cb[w]), 1.0)
        if not (th or ou):
            continue
        sa = 0.0
        sb = 0.0
        ta = 0.0
        tb = 0.0
        for a in range(n):
            sa = max(sa, abs(P[u, a, a]))
            sb = max(sb, abs(Pb[w, a, a]))
            ta = max(ta, abs(Pt[u, a, a]))
            tb = max(tb, abs(Ptb[w, a, a]))
        sP = epsilon + ctol * max(max(sb, sa), 1e-300)
        sT = epsilon + ctol * max(max(tb, ta), 1e-300)
        for a in range(n):
            dp = P[u, a, a] - Pb[w, a, a]
            dt = Pt[u, a, a] - Ptb[w, a, a]
            if not (dp >= -sP and dt >= -sT):
                th = False
            if not (dp <= sP and dt <= sT):
                ou = False
        if not (th or ou):
            continue
        for a in range(n):
            for b in range(n):
                DP[a, b] = P[u, a, b] - Pb[w, a, b]
                DT[a, b] = Pt[u, a, b] - Ptb[w, a, b]
        if th:
            th = _shifted_pd_jit(DP, 1.0, sP, L) and _shifted_pd_jit(DT, 1.0, sT, L)
        if ou:
            ou = _shifted_pd_jit(DP, -1.0, sP, L) and _shifted_pd_jit(DT, -1.0, sT, L)
        theirs[p] = th
        ours[p] = ou
    return theirs, ours


_pairwise_relations_jit = _njit(_pairwise_relations)


#: Columns of the per-block summaries of :func:`append_pass` (then the lower triangles of
#: ``P`` and ``P~`` as in :func:`_shifted_pd_tri`): cost, ``max|diag P|`` and ``max|diag
#: P~|`` (the scales of the pair slack); ``bmin`` holds each column's smallest value over
#: the block, ``bmax`` its largest.
SUMMARY_COST, SUMMARY_SCALE_P, SUMMARY_SCALE_T, SUMMARY_TRI = 0, 1, 2, 3


def _block_may_hold(bmin, bmax, blk, cu, Rc, sa, ta, cq, u, n, epsilon, tol, ctol,
                    th):  # pragma: no cover - compiled
    """Whether block ``blk`` can hold a member ``w`` with ``th`` (w dominates u) or
    ``not th`` (u dominates w) by the tests of :func:`_row_test`, from the block's
    summaries alone (``cq[u]``: the candidate's lower triangles).  ``False`` is exact:
    every member of the block fails the cost test, a diagonal test or a factorisation.

    * Cost and diagonal: each bound is the member's test evaluated at the block's extreme
      values with the same floating-point operations, which are monotone.
    * 2x2 minors: for every member that passes the diagonal tests, the factorised matrix
      ``M = sign D + slack I`` has ``0 <= M_aa <= A``, ``0 <= M_bb <= B`` (bounds from the
      extremes, as above) and ``|M_ab| >= g`` (the distance of 0 from the interval of
      ``M_ab`` over the block), so its minor is at most ``A B - g^2``; when ``g^2`` exceeds
      ``A B (1 + 1e-9)`` the minor is negative beyond what a successful factorisation
      allows (see :func:`_minors_ok`), so every member fails.
    ``Rc`` is the candidate's cost bound ``cu + tol max(|cu|, 1)``."""
    if th:
        if bmin[blk, SUMMARY_COST] > Rc:
            return False
    else:
        lo = bmin[blk, SUMMARY_COST]
        hi = bmax[blk, SUMMARY_COST]
        if cu > hi + tol * max(max(abs(hi), abs(lo)), 1.0):
            return False
    m = n * (n + 1) // 2
    # the largest slack of any pair (u, w in the block)
    sP = epsilon + ctol * max(max(bmax[blk, SUMMARY_SCALE_P], sa), 1e-300)
    sT = epsilon + ctol * max(max(bmax[blk, SUMMARY_SCALE_T], ta), 1e-300)
    for a in range(n):
        d = a * (a + 1) // 2 + a
        if th:
            # w dominates u needs P_u[a,a] - P_w[a,a] >= -slack for some w
            if cq[u, d] - bmin[blk, SUMMARY_TRI + d] < -sP:
                return False
            if cq[u, m + d] - bmin[blk, SUMMARY_TRI + m + d] < -sT:
                return False
        else:
            if cq[u, d] - bmax[blk, SUMMARY_TRI + d] > sP:
                return False
            if cq[u, m + d] - bmax[blk, SUMMARY_TRI + m + d] > sT:
                return False
    for off in range(2):
        o = off * m
        slack = sT if off else sP
        for a in range(1, n):
            ra = a * (a + 1) // 2
            da = o + ra + a
            if th:
                A = (cq[u, da] - bmin[blk, SUMMARY_TRI + da]) + slack
            else:
                A = -(cq[u, da] - bmax[blk, SUMMARY_TRI + da]) + slack
            for b in range(a):
                db = o + b * (b + 1) // 2 + b
                if th:
                    Bv = (cq[u, db] - bmin[blk, SUMMARY_TRI + db]) + slack
                else:
                    Bv = -(cq[u, db] - bmax[blk, SUMMARY_TRI + db]) + slack
                ab = o + ra + b
                lo = cq[u, ab] - bmax[blk, SUMMARY_TRI + ab]
                hi = cq[u, ab] - bmin[blk, SUMMARY_TRI + ab]
                g = max(0.0, max(lo, -hi))
                if g * g > (A * Bv) * (1.0 + 1e-9):
                    return False
    return True


_block_may_hold_jit = None if numba is None else numba.njit(inline="always")(_block_may_hold)


def _shifted_pd_tri(X, u, Y, w, off, sign, shift, L, n):  # pragma: no cover - compiled
    """:func:`_shifted_pd` of ``D = X[u] - Y[w]`` where rows ``X[u]`` and ``Y[w]`` hold lower
    triangles (entry ``(a, b)``, ``b <= a``, at ``off + a (a + 1) / 2 + b``), ``D`` formed
    entry by entry as it is read: the same operations on the same values (the
    factorisation reads only the lower triangle), so the same decision."""
    for a in range(n):
        ra = off + a * (a + 1) // 2
        for b in range(a + 1):
            v = sign * (X[u, ra + b] - Y[w, ra + b]) + (shift if a == b else 0.0)
            for q in range(b):
                v -= L[a, q] * L[b, q]
            if a == b:
                if not (v > 0.0):
                    return False
                L[a, a] = np.sqrt(v)
            else:
                L[a, b] = v / L[b, b]
    return True


_shifted_pd_tri_jit = None if numba is None else numba.njit(inline="always")(_shifted_pd_tri)


def _minors_ok(X, u, Y, w, off, sign, shift, n):  # pragma: no cover - compiled
    """False only when :func:`_shifted_pd_tri` is sure to fail: some 2x2 principal minor
    of ``M = sign (X[u] - Y[w]) + shift I`` (entries formed exactly as the factorisation
    forms them) is negative beyond round-off.  A 2x2 test is a few multiplications where
    the factorisation needs square roots and divisions, and on the double integrator's
    belief sets it rejects nearly every pair whose diagonals pass (a position-velocity
    correlation decides).  Exactness: if the Cholesky of ``M`` succeeds, ``M + E`` is
    positive definite with ``|E_ab| <= g sqrt(M~_aa M~_bb)``, ``g = (n+1)u / (1-(n+1)u)``
    (Higham, Thm 10.3), so every minor ``M_aa M_bb - M_ab^2 >= -4g/(1-g)^2 M_aa M_bb``, and
    its floating-point value is within ``2u (M_aa M_bb + M_ab^2)`` of that: the margin
    ``1e-12 (M_aa M_bb + M_ab^2)`` is orders of magnitude above both for any n < 10^3."""
    for a in range(1, n):
        ra = off + a * (a + 1) // 2
        maa = sign * (X[u, ra + a] - Y[w, ra + a]) + shift
        for b in range(a):
            db = off + b * (b + 1) // 2 + b
            mbb = sign * (X[u, db] - Y[w, db]) + shift
            mab = sign * (X[u, ra + b] - Y[w, ra + b])
            pr = maa * mbb
            r = mab * mab
            if pr - r < -1e-12 * (pr + r):
                return False
    return True


_minors_ok_jit = None if numba is None else numba.njit(inline="always")(_minors_ok)


def _row_test(th, cu, Rc, sa, ta, cq, i, acost, tri, asP, asT, q, epsilon, tol, ctol, L,
              n):  # pragma: no cover - compiled
    """One direction of :func:`_pairwise_relations` for candidate ``i`` and index row ``q``
    (``th``:
    the row's node dominates the candidate; else the reverse), on lower triangles
    (``cq[i]``, ``tri[q]``: those of ``P`` then those of ``P~``, see
    :func:`_shifted_pd_tri`), with the candidate's cost bound ``Rc`` and scales ``sa``,
    ``ta`` and the row's scales ``asP[q]``, ``asT[q]`` computed once: the same tests on the
    same values with the same floating-point operations, so the same answer; the 2x2
    minors (:func:`_minors_ok`) only skip factorisations that would fail."""
    if th:
        if not (acost[q] <= Rc):
            return False
    else:
        cw = acost[q]
        if not (cu <= cw + tol * max(abs(cw), 1.0)):
            return False
    m = n * (n + 1) // 2
    sP = epsilon + ctol * max(max(asP[q], sa), 1e-300)
    sT = epsilon + ctol * max(max(asT[q], ta), 1e-300)
    for a in range(n):
        d = a * (a + 1) // 2 + a
        dp = cq[i, d] - tri[q, d]
        dt = cq[i, m + d] - tri[q, m + d]
        if th:
            if not (dp >= -sP and dt >= -sT):
                return False
        elif not (dp <= sP and dt <= sT):
            return False
    sign = 1.0 if th else -1.0
    if not (_minors_ok_jit(cq, i, tri, q, 0, sign, sP, n)
            and _minors_ok_jit(cq, i, tri, q, m, sign, sT, n)):
        return False
    return (_shifted_pd_tri_jit(cq, i, tri, q, 0, sign, sP, L, n)
            and _shifted_pd_tri_jit(cq, i, tri, q, m, sign, sT, L, n))


_row_test_jit = None if numba is None else numba.njit(inline="always")(_row_test)


def _append_core(slot, parents, c, P, Pt, cq, soff, scount, index, B, store, n0, params, out,
                 n):  # pragma: no cover - compiled
    """AppendBelief's sequential pass over the candidates ``i`` (cost ``c[i]``, ``P[i]``,
    ``Pt[i]``, parent node ``parents[i]``) in order, exactly as
    :meth:`bbt.engine.belief.BeliefTree.append_batch` decides it, with each vertex's alive
    set scanned through its index instead of tested pair by pair.

    The vertex of candidate ``i`` is ``slot[i]``; the nodes at slot ``s`` are the rows
    ``q`` in ``[soff[s], soff[s] + scount[s])`` of the index arrays: node ``ids[q]`` (it
    may be dead: ``alive`` decides) with copies of its cost ``acost[q]``, the lower
    triangles of its ``P`` and ``P~`` in ``tri[q]`` (``cq[i]``: the candidate's, see
    :func:`_shifted_pd_tri`) and its scales ``asP[q] = max|diag P|``, ``asT[q]`` (of
    ``P~``).  ``soff[s]`` is a multiple of ``B``, and row ``q // B`` of ``bmin`` / ``bmax``
    summarises the block of ``B`` rows holding ``q`` (columns ``SUMMARY_*``).  A block
    whose summaries rule out every member is skipped (:func:`_block_may_hold`); the other
    members are tested by :func:`_row_test`.  An added candidate is appended to its
    slot's rows (the caller leaves room for every candidate) and its block's summaries,
    and ``scount[s]`` grows, so later candidates see it.

    The search for a node that dominates the candidate stops at the first one; the nodes
    it dominates are pruned with their descendants (``first_child`` / ``next_sib``: the
    tree's child lists), their ids written to ``pruned`` and the number of nodes created
    at that moment to ``pruned_when``.  An added candidate becomes node ``n0 + j`` (the
    ``j``-th added): its cost, ``P``, ``P~``, ``alive`` flag and child link are written to
    the node arrays.  ``status[i]``: 0 skipped (dead parent), 1 dominated, 2 added.
    Returns ``(added, pruned)``.  ``counters`` accumulates: blocks skipped, blocks
    scanned, pairs tested in searches that found a dominating node, pairs tested in
    searches that found none, pairs tested in the searches for dominated nodes, and the
    number of dominated candidates.

    Arrays come in tuples (Numba's inliner takes at most a few dozen arguments):
    ``index = (ids, acost, tri, asP, asT, bmin, bmax)``, ``store = (C, Pa, Pta, alive,
    first_child, next_sib)``, ``params = (epsilon, tol, ctol)`` and ``out = (status,
    pruned, pruned_when, stack, counters)``."""
    ids, acost, tri, asP, asT, bmin, bmax = index
    C, Pa, Pta, alive, first_child, next_sib = store
    epsilon, tol, ctol = params
    status, pruned, pruned_when, stack, counters = out
    k = c.shape[0]
    m2 = cq.shape[1]
    L = np.empty((n, n))
    added = 0
    npruned = 0
    skipped = scanned = found_pairs = free_pairs = prune_pairs = n_dominated = 0
    for i in range(k):
        par = parents[i]
        if not alive[par]:
            status[i] = 0
            continue
        s = slot[i]
        cu = c[i]
        Rc = cu + tol * max(abs(cu), 1.0)
        sa = 0.0
        ta = 0.0
        for a in range(n):
            sa = max(sa, abs(P[i, a, a]))
            ta = max(ta, abs(Pt[i, a, a]))
        m0 = soff[s]
        m1 = m0 + scount[s]
        b0 = m0 // B
        b1 = (m1 + B - 1) // B
        # 1. is the candidate dominated by an alive node at its vertex?
        dominated = False
        tested = 0
        for blk in range(b0, b1):
            if not _block_may_hold_jit(bmin, bmax, blk, cu, Rc, sa, ta, cq, i, n,
                                       epsilon, tol, ctol, True):
                skipped += 1
                continue
            scanned += 1
            lo = blk * B
            for q in range(lo, min(lo + B, m1)):
                if alive[ids[q]]:
                    tested += 1
                    if _row_test_jit(True, cu, Rc, sa, ta, cq, i, acost, tri, asP, asT, q,
                                     epsilon, tol, ctol, L, n):
                        dominated = True
                        break
            if dominated:
                break
        if dominated:
            status[i] = 1
            found_pairs += tested
            n_dominated += 1
            continue
        free_pairs += tested
        # 2. prune every alive node at the vertex that the candidate dominates
        when = n0 + added
        for blk in range(b0, b1):
            if not _block_may_hold_jit(bmin, bmax, blk, cu, Rc, sa, ta, cq, i, n,
                                       epsilon, tol, ctol, False):
                skipped += 1
                continue
            scanned += 1
            lo = blk * B
            for q in range(lo, min(lo + B, m1)):
                w = ids[q]
                if alive[w]:
                    prune_pairs += 1
                    if _row_test_jit(False, cu, Rc, sa, ta, cq, i, acost, tri, asP, asT, q,
                                     epsilon, tol, ctol, L, n):
                        npruned = _prune_jit(w, alive, first_child, next_sib, stack,
                                             pruned, pruned_when, npruned, when)
        if not alive[par]:
            # it dominated one of its own ancestors and pruned the branch it hangs from
            status[i] = 1
            continue
        # 3. add it: to the node arrays, the tree's child lists and its slot's rows
        w = n0 + added
        C[w] = cu
        for a in range(n):
            for b in range(n):
                Pa[w, a, b] = P[i, a, b]
                Pta[w, a, b] = Pt[i, a, b]
        alive[w] = True
        first_child[w] = -1
        next_sib[w] = first_child[par]
        first_child[par] = w
        r = m1
        ids[r] = w
        acost[r] = cu
        for j in range(m2):
            tri[r, j] = cq[i, j]
        asP[r] = sa
        asT[r] = ta
        blk = r // B
        fresh = r % B == 0
        _merge_summary_jit(bmin, bmax, blk, fresh, SUMMARY_COST, cu)
        _merge_summary_jit(bmin, bmax, blk, fresh, SUMMARY_SCALE_P, sa)
        _merge_summary_jit(bmin, bmax, blk, fresh, SUMMARY_SCALE_T, ta)
        for j in range(m2):
            _merge_summary_jit(bmin, bmax, blk, fresh, SUMMARY_TRI + j, cq[i, j])
        scount[s] += 1
        added += 1
        status[i] = 2
    counters[0] += skipped
    counters[1] += scanned
    counters[2] += found_pairs
    counters[3] += free_pairs
    counters[4] += prune_pairs
    counters[5] += n_dominated
    return added, npruned


def _merge_summary(bmin, bmax, blk, fresh, col, x):  # pragma: no cover - compiled
    """Enter value ``x`` in column ``col`` of block ``blk``'s summaries (``fresh``: the
    block's first row)."""
    if fresh:
        bmin[blk, col] = x
        bmax[blk, col] = x
    else:
        bmin[blk, col] = min(bmin[blk, col], x)
        bmax[blk, col] = max(bmax[blk, col], x)


_merge_summary_jit = None if numba is None else numba.njit(inline="always")(_merge_summary)


def _prune(root, alive, first_child, next_sib, stack, pruned, pruned_when, npruned,
           when):  # pragma: no cover - compiled
    """Mark ``root`` and its alive descendants dead (as :meth:`BeliefTree.prune`), append
    their ids to ``pruned`` (and ``when`` to ``pruned_when``); returns the new count."""
    stack[0] = root
    top = 1
    while top > 0:
        top -= 1
        v = stack[top]
        if not alive[v]:
            continue
        alive[v] = False
        pruned[npruned] = v
        pruned_when[npruned] = when
        npruned += 1
        ch = first_child[v]
        while ch >= 0:
            stack[top] = ch
            top += 1
            ch = next_sib[ch]
    return npruned


_prune_jit = None if numba is None else numba.njit(inline="always")(_prune)
_append_core_jit = None if numba is None else numba.njit(inline="always")(_append_core)


def _append_pass(slot, parents, c, P, Pt, cq, soff, scount, index, B, store, n0, params,
                 out):  # pragma: no cover - compiled
    """:func:`_append_core` for any state dimension."""
    return _append_core_jit(slot, parents, c, P, Pt, cq, soff, scount, index, B, store, n0,
                            params, out, P.shape[1])


def _append_pass4(slot, parents, c, P, Pt, cq, soff, scount, index, B, store, n0, params,
                  out):  # pragma: no cover - compiled
    """:func:`_append_core` compiled for n = 4 (constant loop bounds: unrolled tests)."""
    return _append_core_jit(slot, parents, c, P, Pt, cq, soff, scount, index, B, store, n0,
                            params, out, 4)


_append_pass_jit = _njit(_append_pass)
_append_pass4_jit = _njit(_append_pass4)


def append_pass_available() -> bool:
    """Whether :func:`append_pass` runs (Numba installed and the compiled kernels selected)."""
    return not _off() and _append_pass_jit is not None


def append_pass(*args):
    """Run :func:`_append_core` (arguments as documented there, already contiguous and of
    the right dtypes), or return None when the compiled kernels are not selected."""
    if _off() or _append_pass_jit is None:
        return None
    kernel = _append_pass4_jit if args[3].shape[1] == 4 else _append_pass_jit
    return kernel(*args)


def pairwise_relations(c, P, Pt, cb, Pb, Ptb, epsilon, tol, ia=None, ib=None, rel=0.0):
    """Compiled ``(b_dom_a, a_dom_b)`` for the pairs ``(ia[p], ib[p])`` (default: aligned
    stacks, ``ia = ib = arange``), or None without Numba.  ``rel``: the relative part of the
    covariance slack (see :func:`bbt.engine.belief.pairwise_relations`)."""
    if _off() or _pairwise_relations_jit is None:
        return None
    if ia is None:
        ia = ib = np.arange(np.shape(c)[0])
    return _pairwise_relations_jit(
        np.ascontiguousarray(c, dtype=float), np.ascontiguousarray(P, dtype=float),
        np.ascontiguousarray(Pt, dtype=float), np.asarray(ia, dtype=np.int64),
        np.ascontiguousarray(cb, dtype=float), np.ascontiguousarray(Pb, dtype=float),
        np.ascontiguousarray(Ptb, dtype=float), np.asarray(ib, dtype=np.int64),
        float(epsilon), float(tol), float(max(tol, rel)))


def _box_clearance(x, y, xmin, xmax, ymin, ymax, boxes):  # pragma: no cover - compiled
    """Distance from each point to the bounds' boundary or the nearest box, 0 in collision
    (outside or on the bounds, inside or on a box) and for non-finite points."""
    S = x.shape[0]
    out = np.zeros(S)
    for s in range(S):
        px = x[s]
        py = y[s]
        if not (np.isfinite(px) and np.isfinite(py)):
            continue
        if not (px > xmin and px < xmax and py > ymin and py < ymax):
            continue
        d = min(min(px - xmin, xmax - px), min(py - ymin, ymax - py))
        hit = False
        for j in range(boxes.shape[0]):
            dx = max(max(boxes[j, 0] - px, px - boxes[j, 2]), 0.0)
            dy = max(max(boxes[j, 1] - py, py - boxes[j, 3]), 0.0)
            if dx == 0.0 and dy == 0.0:
                hit = True
                break
            d = min(d, np.sqrt(dx * dx + dy * dy))
        if not hit:
            out[s] = d
    return out


_box_clearance_jit = _njit(_box_clearance)


def box_clearance(env, points):
    """Compiled :meth:`Environment.clearance` for environments whose obstacles are all
    axis-aligned boxes, or None (Numba unavailable, or other obstacles)."""
    if _off() or _box_clearance_jit is None or env._gen_idx.size or env._ncv_idx.size:
        return None
    boxes = _boxes(env)
    return _box_clearance_jit(np.ascontiguousarray(points[:, 0]),
                              np.ascontiguousarray(points[:, 1]), float(env._xmin),
                              float(env._xmax), float(env._ymin), float(env._ymax), boxes)


def _slab(p, d, lo, hi, t0, t1):  # pragma: no cover - compiled
    """Clip the parameter interval ``[t0, t1]`` of ``p + t d`` to the slab ``lo <= . <= hi``;
    an empty result has ``t0 > t1``."""
    if d == 0.0:
        if p < lo or p > hi:
            return 1.0, 0.0
        return t0, t1
    ta = (lo - p) / d
    tb = (hi - p) / d
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


_slab_jit = _njit(_slab)


def _segments_hit_boxes(P, starts, ends, boxes):  # pragma: no cover - compiled
    """For each polyline ``P[starts[i]:ends[i]]``: whether any of its segments (or its lone
    point) meets any closed box, by clipping the segment's parameter interval against the
    box's slabs (Liang-Barsky)."""
    L = starts.shape[0]
    out = np.zeros(L, dtype=np.bool_)
    nb = boxes.shape[0]
    for i in range(L):
        s0 = starts[i]
        s1 = ends[i]
        hit = False
        for k in range(s0, max(s1 - 1, s0 + 1)):
            x0 = P[k, 0]
            y0 = P[k, 1]
            if s1 - s0 >= 2:
                dx = P[k + 1, 0] - x0
                dy = P[k + 1, 1] - y0
            else:
                dx = 0.0
                dy = 0.0
            for j in range(nb):
                t0, t1 = _slab_jit(x0, dx, boxes[j, 0], boxes[j, 2], 0.0, 1.0)
                if t0 <= t1:
                    t0, t1 = _slab_jit(y0, dy, boxes[j, 1], boxes[j, 3], t0, t1)
                    if t0 <= t1:
                        hit = True
                        break
            if hit:
                break
        out[i] = hit
    return out


_segments_hit_boxes_jit = _njit(_segments_hit_boxes)


def polylines_hit_boxes(env, P, starts, ends):
    """Compiled "does polyline i meet an obstacle" for box-only maps, or None."""
    if _off() or _segments_hit_boxes_jit is None or env._gen_idx.size or env._ncv_idx.size:
        return None
    return _segments_hit_boxes_jit(np.ascontiguousarray(P, dtype=float),
                                   np.asarray(starts, dtype=np.int64),
                                   np.asarray(ends, dtype=np.int64), _boxes(env))


_warm = False


def _riccati_gains(A, B, Q, R, S0, K):  # pragma: no cover - compiled
    """Backward Riccati recursion of :func:`steering.gains.tv_lqr` into ``K`` (T, m, n):
    ``K_k = -(R + B' S B)^-1 B' S A``, ``S <- sym(Q + A' S (A + B K))``, the m x m solve by
    Cholesky (``R + B' S B`` is positive definite for positive definite ``R``).  Returns
    False if a pivot is not positive."""
    T, n, m = B.shape
    S = S0.copy()
    SB = np.empty((n, m))
    H = np.empty((m, m))
    F = np.empty((m, n))
    L = np.empty((m, m))
    Acl = np.empty((n, n))
    W = np.empty((n, n))
    for k in range(T - 1, -1, -1):
        Ak, Bk = A[k], B[k]
        for a in range(n):
            for c in range(m):
                v = 0.0
                for q in range(n):
                    v += S[a, q] * Bk[q, c]
                SB[a, c] = v
        for c in range(m):
            for d in range(m):
                v = R[c, d]
                for q in range(n):
                    v += Bk[q, c] * SB[q, d]
                H[c, d] = v
            for b in range(n):
                v = 0.0
                for q in range(n):
                    v += SB[q, c] * Ak[q, b]
                F[c, b] = v
        for a in range(m):                      # H = L L'
            for b in range(a + 1):
                v = 0.5 * (H[a, b] + H[b, a])
                for q in range(b):
                    v -= L[a, q] * L[b, q]
                if a == b:
                    if not (v > 0.0):
                        return False
                    L[a, a] = np.sqrt(v)
                else:
                    L[a, b] = v / L[b, b]
        for b in range(n):                      # K[:, b] = -H^-1 F[:, b]
            for a in range(m):
                v = F[a, b]
                for q in range(a):
                    v -= L[a, q] * K[k, q, b]
                K[k, a, b] = v / L[a, a]
            for a in range(m - 1, -1, -1):
                v = K[k, a, b]
                for q in range(a + 1, m):
                    v -= L[q, a] * K[k, q, b]
                K[k, a, b] = v / L[a, a]
            for a in range(m):
                K[k, a, b] = -K[k, a, b]
        for a in range(n):                      # Acl = A + B K
            for b in range(n):
                v = Ak[a, b]
                for c in range(m):
                    v += Bk[a, c] * K[k, c, b]
                Acl[a, b] = v
        for a in range(n):                      # W = S Acl
            for b in range(n):
                v = 0.0
                for q in range(n):
                    v += S[a, q] * Acl[q, b]
                W[a, b] = v
        for a in range(n):                      # S = Q + A' W, symmetrised
            for b in range(a, n):
                v1 = 0.0
                v2 = 0.0
                for q in range(n):
                    v1 += Ak[q, a] * W[q, b]
                    v2 += Ak[q, b] * W[q, a]
                S[a, b] = Q[a, b] + 0.5 * (v1 + v2)
                S[b, a] = S[a, b]
    return True


_riccati_gains_jit = _njit(_riccati_gains)


def tv_lqr_gains(A, B, Q, R, S0):
    """Compiled finite-horizon LQR gains (see :func:`steering.gains.tv_lqr`), or None
    without Numba (or when a pivot fails: the caller's NumPy loop then raises)."""
    if _off() or _riccati_gains_jit is None:
        return None
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    T, n, m = B.shape
    K = np.empty((T, m, n))
    ok = _riccati_gains_jit(A, B, np.ascontiguousarray(Q, dtype=float),
                            np.ascontiguousarray(R, dtype=float),
                            np.ascontiguousarray(S0, dtype=float), K)
    return K if ok else None


def warm_up() -> None:
    """Load (or compile) every kernel once on tiny inputs, so that a planner's clock does not
    include loading the compiled code: :class:`bbt.engine.search.BeliefPlanner` calls this
    while it is constructed.  Does nothing after the first call or without Numba."""
    global _warm
    if _warm or not ENABLED:
        return
    _warm = True
    stamp = _warm_stamp()
    if stamp is not None and not stamp.exists():
        import sys

        print("bbt: compiling the numerical kernels once (the first run after installing or "
              "updating bbt; about a minute; later runs load them from the cache)",
              file=sys.stderr, flush=True)
    _compile_all()
    if stamp is not None:
        with contextlib.suppress(OSError):
            stamp.parent.mkdir(parents=True, exist_ok=True)
            stamp.touch()


def _warm_stamp():
    """A file that exists once :func:`warm_up` has compiled this version of the kernels
    into Numba's cache (named by the kernel sources' sizes and times and Numba's version;
    None where it cannot be placed)."""
    import hashlib
    from pathlib import Path

    here = Path(__file__).resolve().parent
    try:
        key = [numba.__version__] + [f"{f.name}:{f.stat().st_size}:{f.stat().st_mtime_ns}"
                                     for f in sorted(here.glob("*.py"))]
    except OSError:
        return None
    digest = hashlib.sha1("|".join(key).encode()).hexdigest()[:16]
    root = Path(os.environ.get("NUMBA_CACHE_DIR") or here / "__pycache__")
    return root / f"bbt-kernels-{digest}.stamp"


def _pair_reduce(at, vals, width, N, delta):  # pragma: no cover - compiled
    """Per pair ``i`` of a batch whose step probabilities ``vals`` sit at the flat indices
    ``at`` (increasing) of an ``(N, width)`` array of zeros: ``probs.max(1)``,
    ``probs.argmax(1)`` and ``(probs >= delta).any(1)`` of that array, without building
    it."""
    best = np.zeros(N)
    worst = np.zeros(N, dtype=np.int64)
    viol = np.zeros(N, dtype=np.bool_)
    for j in range(at.shape[0]):
        r = at[j] // width
        p = vals[j]
        if p > best[r]:
            best[r] = p
            worst[r] = at[j] - r * width
        if p >= delta:
            viol[r] = True
    return best, worst, viol


_pair_reduce_jit = _njit(_pair_reduce)


def pair_reduce(at, vals, width, N, delta):
    """Compiled :func:`_pair_reduce`, or None (no Numba, the NumPy twins selected, or a NaN
    among ``vals``, where ``max`` and ``argmax`` would take it)."""
    if _off() or _pair_reduce_jit is None or np.isnan(vals).any():
        return None
    return _pair_reduce_jit(np.asarray(at, dtype=np.int64), np.asarray(vals, dtype=float),
                            int(width), int(N), float(delta))


def _closed_form_edges(XA, XB, Zmap, dt, penalty, Ts, Umap, Apow, SV, sv_off, Gamma, m,
                       rtol2):  # pragma: no cover - compiled
    """:meth:`steering.linear.ClosedFormLinear.connect` for the pairs ``(XA[p], XB[p])``:
    per pair the horizon index ``i`` minimising ``J_i = dt |Z_i [x_b; x_a]|^2 + penalty_i``
    (the first minimum, a NaN taken at once, as ``np.argmin``), then with ``T = Ts[i]``
    ``c = Umap_i (x_b - A^T x_a)``, ``u = SV_i c`` and the states ``A^k x_a + Gamma u``
    (the blocks ``j >= k`` of ``Gamma`` are zero and skipped).  Every sum is taken in index
    order.  Returns ``(index, T, energy, status, miss, offsets, states, controls)``:
    ``status`` 0 for an edge, 1 for a cost that is not finite, 2 for a non-finite result,
    3 for controls that miss ``x_b`` by ``sqrt(miss)`` (relative tolerance ``sqrt(rtol2)``);
    the edge's states (``(T + 1) n``, with ``x_a`` and ``x_b`` written at its ends) and
    controls (``T m``) at ``offsets[p]`` of the packed outputs (``(T + 1) n`` and ``T m``
    per pair, also for a failure)."""
    K, n = XA.shape
    nT = Ts.shape[0]
    idx = np.zeros(K, dtype=np.int64)
    steps = np.zeros(K, dtype=np.int64)
    energy = np.zeros(K)
    status = np.zeros(K, dtype=np.int64)
    miss = np.zeros(K)
    for p in range(K):
        best = 0.0
        bi = 0
        for t in range(nT):
            acc = 0.0
            for a in range(n):
                r = t * n + a
                z = 0.0
                for b in range(n):
                    z += Zmap[r, b] * XB[p, b]
                for b in range(n):
                    z += Zmap[r, n + b] * XA[p, b]
                acc += z * z
            J = dt * acc + penalty[t]
            if J != J:
                best = J
                bi = t
                break
            if t == 0 or J < best:
                best = J
                bi = t
        idx[p] = bi
        steps[p] = Ts[bi]
        if not np.isfinite(best):
            status[p] = 1
    offs = np.zeros(K + 1, dtype=np.int64)
    coffs = np.zeros(K + 1, dtype=np.int64)
    for p in range(K):
        offs[p + 1] = offs[p] + (steps[p] + 1) * n
        coffs[p + 1] = coffs[p] + steps[p] * m
    states = np.zeros(offs[K])
    controls = np.zeros(coffs[K])
    ATx = np.zeros(n)
    c = np.zeros(n)
    for p in range(K):
        if status[p] != 0:
            continue
        i = idx[p]
        T = steps[p]
        for a in range(n):
            v = 0.0
            for b in range(n):
                v += Apow[T, a, b] * XA[p, b]
            ATx[a] = v
        e = 0.0
        for a in range(n):
            v = 0.0
            for b in range(n):
                v += Umap[i, a, b] * (XB[p, b] - ATx[b])
            c[a] = v
            e += v * v
        energy[p] = e
        u0 = coffs[p]
        base = sv_off[i]
        for j in range(T * m):
            v = 0.0
            for a in range(n):
                v += SV[base + j, a] * c[a]
            controls[u0 + j] = v
        s0 = offs[p]
        ok = np.isfinite(e)
        for k in range(T + 1):
            for a in range(n):
                v = 0.0
                for b in range(n):
                    v += Apow[k, a, b] * XA[p, b]
                row = k * n + a
                for j in range(k * m):
                    v += Gamma[row, j] * controls[u0 + j]
                states[s0 + row] = v
                if not np.isfinite(v):
                    ok = False
        if not ok:
            status[p] = 2
            continue
        miss2 = 0.0
        scale2 = 0.0
        for a in range(n):
            r = states[s0 + T * n + a] - XB[p, a]
            miss2 += r * r
            scale2 += XB[p, a] * XB[p, a] + ATx[a] * ATx[a]
        if miss2 > rtol2 * scale2 and miss2 > 0.0:
            status[p] = 3
            miss[p] = miss2
            continue
        for a in range(n):
            states[s0 + a] = XA[p, a]
            states[s0 + T * n + a] = XB[p, a]
    return idx, steps, energy, status, miss, offs, states, controls


_closed_form_edges_jit = _njit(_closed_form_edges)


def closed_form_edges(XA, XB, Zmap, dt, penalty, Ts, Umap, Apow, SV, sv_off, Gamma, m,
                      rtol2):
    """Compiled :func:`_closed_form_edges`, or None (Numba unavailable, or the NumPy
    twins selected with :func:`use`)."""
    if _off() or _closed_form_edges_jit is None:
        return None
    return _closed_form_edges_jit(XA, XB, Zmap, float(dt), penalty, Ts, Umap, Apow, SV,
                                  sv_off, Gamma, int(m), float(rtol2))


#: Functions that compile other modules' kernels in :func:`warm_up` (registered by those
#: modules on import, e.g. :mod:`bbt.engine.footprint`).
WARMERS: list = []


def _compile_all() -> None:
    for warm in WARMERS:
        warm()
    z = np.zeros(1)
    box = np.array([[0.0, 0.0, 1.0, 1.0]])
    _mc_tail_counts_jit(z, z, z + 1, z, z + 1, np.zeros(1, np.int64), np.ones(1, np.int64),
                        z, z, -1.0, 2.0, -1.0, 2.0, box, np.zeros((0, 4)),
                        np.zeros(1, np.int64), np.zeros((0, 2)), np.zeros(0), 0.0)
    for kernel, d in ((_propagate_ti_jit, 2), (_propagate_ti4_jit, 4), (_propagate_tv_jit, 3),
                      *((k, n) for n, k in _propagate_tv_by_n.items())):
        e = np.eye(d)[None]
        e4 = e[None]
        kernel(e, 0.5 * e, np.ones(1, np.int64), np.ones((1, 2)), np.ones((1, 2)), np.ones(1),
               1.0, True, np.arange(2), e4, e4, e4, e4, np.zeros(1, np.int64))
    for kernel, d in ((_propagate3_jit, 4), *((k, n) for n, k in _propagate3_by_n.items())):
        e = np.eye(d)[None]
        e4 = e[None]
        kernel(e, 0.5 * e, np.ones(1, np.int64), np.ones((1, 2)), np.ones((1, 2)), np.ones(1),
               1.0, True, np.arange(3), e4, e4, e4, e4, np.zeros(1, np.int64), True, 2)
    for d, kernel in _lanes_jit.items():
        e = np.eye(d)[None]
        e4 = e[None]
        kernel(e, 0.5 * e, np.ones(1, np.int64), np.ones((1, 2)), np.ones((1, 2)), np.ones(1),
               1.0, True, np.arange(2), e4, e4, e4, e4, np.zeros(1, np.int64))
    eye = np.eye(2)[None]
    idx = np.zeros(1, np.int64)
    _pairwise_relations_jit(z, eye, eye, idx, z, eye, eye, idx, 0.0, 1e-10, 1e-10)
    for d in (2, 4):
        e = np.eye(d)[None]
        e2 = np.concatenate([e, e])
        summ = np.zeros((1, 3 + d * (d + 1)))
        m1 = -np.ones(2, np.int64)
        kernel = _append_pass4_jit if d == 4 else _append_pass_jit
        tri = np.zeros((1, d * (d + 1)))
        kernel(idx, idx, z + 1, e, e, tri, idx, idx + 1,
               (idx, z, tri, z + 1, z + 1, summ, summ), 16,
               (np.zeros(2), e2, e2.copy(), np.array([True, False]), m1, m1.copy()), 1,
               (0.0, 1e-10, 1e-10), (np.zeros(1, np.int8), np.zeros(2, np.int64),
                                     np.zeros(2, np.int64), np.zeros(2, np.int64),
                                     np.zeros(6, np.int64)))
    _box_clearance_jit(z + 0.5, z + 0.5, 0.0, 2.0, 0.0, 2.0, box)
    _pair_reduce_jit(np.zeros(1, np.int64), z, 1, 1, 0.5)
    one = np.ones((1, 2))
    _closed_form_edges_jit(one, one, np.ones((2, 4)), 1.0, np.zeros(1), np.ones(1, np.int64),
                           np.ones((1, 2, 2)), np.ones((2, 2, 2)), np.ones((1, 2)),
                           np.zeros(2, np.int64), np.zeros((4, 1)), 1, 1e-16)
    _segments_hit_boxes_jit(np.zeros((2, 2)), idx, idx + 2, box)
    e2 = np.eye(2)
    _riccati_gains_jit(e2[None], e2[None, :, :1], e2, e2[:1, :1], e2, np.empty((1, 1, 2)))


# ------------------------------------------------------------------ 3-D workspaces
def _near_boxes3(bbox, c, r, out):  # pragma: no cover - compiled
    """Write into ``out`` the indices of the boxes ``bbox`` (B, 6) that meet the cube
    ``c +- r``; returns how many."""
    k = 0
    for j in range(bbox.shape[0]):
        ok = True
        for a in range(3):
            if bbox[j, a] > c[a] + r or bbox[j, 3 + a] < c[a] - r:
                ok = False
        if ok:
            out[k] = j
            k += 1
    return k


_near_boxes3_jit = None if numba is None else numba.njit(inline="always")(_near_boxes3)


#: Points per block of :func:`_mc_tail_counts3` (the count is tested against its limit per
#: block).
_TAIL_BLOCK3 = 64


def _block_count(flags, n, cnt, lim):  # pragma: no cover - compiled
    """Add the hits ``flags[:n]`` of one block of a tail to the count ``cnt``, stopping at
    ``lim``: ``(count, k)`` with ``k`` the index in the block of the hit at which the count
    reached ``lim`` (where a point-by-point loop would have stopped), else ``-1``."""
    h = 0
    for k in range(n):
        h += flags[k]
    if cnt + h < lim:
        return cnt + h, -1
    for k in range(n):
        if flags[k]:
            cnt += 1
            if cnt >= lim:
                return cnt, k
    return cnt, -1


_block_count_jit = None if numba is None else numba.njit(inline="always")(_block_count)


def _mc_tail_counts3(mu, L, reach, start, limit, zs, lo, hi, boxes, gen_bbox, gen_start,
                     gen_a, gen_b, tol):  # pragma: no cover - compiled
    """The 3-D twin of :func:`_mc_tail_counts`: per step ``s``, how many of the norm-sorted
    samples ``zs[start[s]:]`` put ``mu[s] + L[s] z`` in collision (outside or on the bounds
    ``lo``/``hi``, in a box of ``boxes`` (B, 6), or in a convex polyhedron of the stacked
    faces ``gen_a``/``gen_b``), counting up to ``limit[s]``; and the points tested.  Only
    the obstacles whose bounding box meets the cube ``mu[s] +- reach[s]`` are tested (every
    sample lies in it).

    The points are tested in blocks of :data:`_TAIL_BLOCK3`: a block's points are
    computed into arrays, then each test runs over the block's points without branches
    (the comparisons combined with ``&`` and ``|``, with the same floating-point
    expressions and NaN compares as a per-point test), which leaves the loops free of
    data-dependent jumps.  The count is tested against the limit per block; in the block
    where it reaches the limit, the flags are read one point at a time to find the point
    where a loop that stops at the ``limit``-th hit would have stopped, so the counts and
    the points tested are exactly that loop's."""
    S = mu.shape[0]
    N = zs.shape[0]
    hits = np.zeros(S, dtype=np.int64)
    tested = np.zeros(S, dtype=np.int64)
    nb = boxes.shape[0]
    ng = gen_bbox.shape[0]
    near_b = np.empty(nb, dtype=np.int64)
    near_g = np.empty(ng, dtype=np.int64)
    zT = np.empty((3, N))                   # the samples by coordinate, read contiguously
    for i in range(N):
        zT[0, i] = zs[i, 0]
        zT[1, i] = zs[i, 1]
        zT[2, i] = zs[i, 2]
    P0 = np.empty(_TAIL_BLOCK3)             # a block's points
    P1 = np.empty(_TAIL_BLOCK3)
    P2 = np.empty(_TAIL_BLOCK3)
    H = np.empty(_TAIL_BLOCK3, dtype=np.uint8)      # and whether they collide
    inside = np.empty(_TAIL_BLOCK3, dtype=np.uint8)
    for s in range(S):
        r = reach[s]
        kb = _near_boxes3_jit(boxes, mu[s], r, near_b)
        kg = _near_boxes3_jit(gen_bbox, mu[s], r, near_g)
        m0, m1, m2 = mu[s, 0], mu[s, 1], mu[s, 2]
        a00, a01, a02 = L[s, 0, 0], L[s, 0, 1], L[s, 0, 2]
        a10, a11, a12 = L[s, 1, 0], L[s, 1, 1], L[s, 1, 2]
        a20, a21, a22 = L[s, 2, 0], L[s, 2, 1], L[s, 2, 2]
        l0, l1, l2 = lo[0], lo[1], lo[2]
        u0, u1, u2 = hi[0], hi[1], hi[2]
        lim = limit[s]
        st = start[s]
        cnt = 0
        t = N - st if N > st else 0
        i0 = st
        while i0 < N:
            n = min(_TAIL_BLOCK3, N - i0)
            for k in range(n):
                z0, z1, z2 = zT[0, i0 + k], zT[1, i0 + k], zT[2, i0 + k]
                x = m0 + ((a00 * z0 + a01 * z1) + a02 * z2)
                y = m1 + ((a10 * z0 + a11 * z1) + a12 * z2)
                w = m2 + ((a20 * z0 + a21 * z1) + a22 * z2)
                P0[k] = x
                P1[k] = y
                P2[k] = w
                # not strictly inside the bounds (NaN: outside)
                H[k] = 1 - int((x > l0) & (x < u0) & (y > l1) & (y < u1) & (w > l2)
                               & (w < u2))
            for q in range(kb):
                j = near_b[q]
                b0, b1, b2 = boxes[j, 0], boxes[j, 1], boxes[j, 2]
                b3, b4, b5 = boxes[j, 3], boxes[j, 4], boxes[j, 5]
                for k in range(n):        # in the closed box (not below or above a side)
                    H[k] |= 1 - int((P0[k] < b0) | (P0[k] > b3) | (P1[k] < b1)
                                    | (P1[k] > b4) | (P2[k] < b2) | (P2[k] > b5))
            for q in range(kg):
                j = near_g[q]
                for k in range(n):
                    inside[k] = 1
                for f in range(gen_start[j], gen_start[j + 1]):
                    c0, c1, c2, cb = gen_a[f, 0], gen_a[f, 1], gen_a[f, 2], gen_b[f]
                    for k in range(n):    # no face value above tol
                        v = (c0 * P0[k] + c1 * P1[k]) + c2 * P2[k]
                        inside[k] &= 1 - int(v - cb > tol)
                for k in range(n):
                    H[k] |= inside[k]
            cnt, stop = _block_count_jit(H, n, cnt, lim)
            if stop >= 0:
                t = i0 + stop + 1 - st
                break
            i0 += n
        hits[s] = cnt
        tested[s] = t
    return hits, tested


_mc_tail_counts3_jit = _njit(_mc_tail_counts3)


def mc_tail_counts3(env, mu, L, reach, start, limit, zs):
    """Compiled 3-D Monte Carlo ``(hit counts, points tested)`` per step for an
    :class:`~bbt.engine.environment3d.Environment3D`, or None (Numba unavailable / the
    NumPy twin selected)."""
    if _off() or _mc_tail_counts3_jit is None:
        return None
    geo = getattr(env, "_kernel_geometry3", None)
    if geo is None:
        boxes = np.ascontiguousarray(env._obs_bbox[env._box_idx], dtype=float).reshape(-1, 6)
        gens = [env.obstacles[i] for i in env._gen_idx]
        gen_bbox = np.ascontiguousarray(np.array([o.bbox for o in gens]).reshape(-1, 6))
        gen_start = np.cumsum([0] + [len(o.b) for o in gens]).astype(np.int64)
        gen_a = np.ascontiguousarray(np.concatenate([o.a for o in gens]) if gens
                                     else np.zeros((0, 3)))
        gen_b = np.ascontiguousarray(np.concatenate([o.b for o in gens]) if gens
                                     else np.zeros(0))
        geo = (np.ascontiguousarray(env._lo), np.ascontiguousarray(env._hi), boxes, gen_bbox,
               gen_start, gen_a, gen_b, float(env.tolerance))
        env._kernel_geometry3 = geo
    return _mc_tail_counts3_jit(np.ascontiguousarray(mu, dtype=float),
                                np.ascontiguousarray(L, dtype=float),
                                np.ascontiguousarray(reach, dtype=float),
                                np.asarray(start, dtype=np.int64),
                                np.asarray(limit, dtype=np.int64), zs, *geo)





def _propagate3(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                A, Acl, GG, KRK, eidx, tv, dpos):  # pragma: no cover - compiled
    return _propagate_core_jit(P0, Pt0, T, noise_var, depth, out_var, margin_sigma,
                               use_margin, marg, A, Acl, GG, KRK, eidx, P0.shape[1], 3, tv,
                               dpos)


def _propagate3_n3(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                   A, Acl, GG, KRK, eidx, tv, dpos):  # pragma: no cover - compiled
    """:func:`_propagate3` for n = 3 (a Dubins robot with a footprint): constant loop
    bounds, the same operations in the same order."""
    return _propagate_core_jit(P0, Pt0, T, noise_var, depth, out_var, margin_sigma,
                               use_margin, marg, A, Acl, GG, KRK, eidx, 3, 3, tv, dpos)


def _propagate3_n6(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,
                   A, Acl, GG, KRK, eidx, tv, dpos):  # pragma: no cover - compiled
    """:func:`_propagate3` for n = 6 (the 3-D double integrator)."""
    return _propagate_core_jit(P0, Pt0, T, noise_var, depth, out_var, margin_sigma,
                               use_margin, marg, A, Acl, GG, KRK, eidx, 6, 3, tv, dpos)


_propagate3_jit = _njit(_propagate3)
_propagate3_by_n = {3: _njit(_propagate3_n3), 6: _njit(_propagate3_n6)}


def propagate_marginal3(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, marg,
                        A, Acl, GG, KRK, tv: bool, eidx=None, dpos: int = 3):
    """Compiled recursion (constant ``(n, n)`` matrices, or ``(E, Tmax, n, n)`` stacks of
    ``E`` edges when ``tv``, pair ``i`` along edge ``eidx[i]``, default ``i``) with a
    3-entry chance marginal ``marg``: a 3-D position (``dpos = 3``), or a planar position
    and the heading of a robot with a footprint (``dpos = 2``: the sensing-margin rule reads
    the position, the first two entries), or None without Numba."""
    if _off() or _propagate3_jit is None:
        return None
    N, n = P0.shape[0], P0.shape[1]
    eidx = np.arange(N) if eidx is None else eidx
    if not tv:
        A, Acl, GG, KRK = (np.asarray(X, dtype=float).reshape(1, 1, n, n)
                           for X in (A, Acl, GG, KRK))
    use_margin = depth is not None
    if depth is None:
        depth = np.zeros((N, noise_var.shape[1]))
        out_var = np.zeros(N)
    run = _propagate3_by_n.get(n) or _propagate3_jit
    return run(
        np.ascontiguousarray(P0, dtype=float), np.ascontiguousarray(Pt0, dtype=float),
        np.asarray(T, dtype=np.int64), np.ascontiguousarray(noise_var, dtype=float),
        np.ascontiguousarray(depth, dtype=float),
        np.ascontiguousarray(out_var, dtype=float).reshape(N), float(margin_sigma),
        bool(use_margin), np.asarray(marg, dtype=np.int64),
        np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(Acl, dtype=float),
        np.ascontiguousarray(GG, dtype=float), np.ascontiguousarray(KRK, dtype=float),
        np.ascontiguousarray(eidx, dtype=np.int64), bool(tv), int(dpos))
