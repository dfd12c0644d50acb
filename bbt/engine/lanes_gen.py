"""Generator of :mod:`bbt.engine._lanes`, the lane-parallel covariance recursion.

The constant-gain recursion of :func:`bbt.engine.kernels._propagate_core` is latency and
instruction bound when it runs one (node, edge) pair at a time: a 4x4 step is ~900 scalar
operations on a chain of square roots and divisions.  The generated kernels run ``WIDTH``
pairs side by side ("lanes", structure of arrays: entry ``(a, b)`` of every lane's matrix is
one contiguous row) with every step of every matrix written out as scalar expressions, so
that LLVM's loop vectorizer turns the loop over lanes into SIMD instructions (4 pairs per
AVX2 register) and keeps the whole step in registers.

The expressions are the scalar kernel's, operation for operation and in the same order
(the same sums from ``0.0``, the same ``+ 0.0``, the same symmetrisations; no ``fastmath``),
so the results are bit for bit those of :func:`bbt.engine.kernels._propagate_core`; the
tests compare them.  Only the lower triangles of the symmetric ``P~`` and ``P^`` are kept:
the scalar kernel's matrices are exactly symmetric after its first step (mirrored
products, averaged transposes), so the upper triangle carries no information; the caller
uses the generated kernels only for exactly symmetric starts.  A lane whose Cholesky pivot
fails stops there (NaN results), like the scalar kernel's ``break``; a lane past its
edge's last step is left unchanged.

``python -m bbt.engine.lanes_gen > bbt/engine/_lanes.py`` regenerates the module (a test
checks that it is current).  The generated code is plain Python (it runs, slowly, without
Numba); :mod:`bbt.engine.kernels` compiles it.
"""

from __future__ import annotations

import ast

#: State dimensions with a generated kernel (the position is state entries 0 and 1): the
#: planar single and double integrators (each kernel costs a few seconds to compile once).
DIMENSIONS = (2, 4)
#: Pairs per block (the lanes).
WIDTH = 16
#: The planar position marginal the generated kernels read (state indices).
MARG = (0, 1)


def _tri(a: int, b: int) -> int:
    """Row of entry (a, b) of a symmetric matrix stored as its lower triangle."""
    a, b = max(a, b), min(a, b)
    return a * (a + 1) // 2 + b


def _sym(name: str, a: int, b: int) -> str:
    a, b = max(a, b), min(a, b)
    return f"{name}{a}_{b}"


def _sum0(terms) -> str:
    """``((0.0 + t0) + t1) + ...``: the scalar kernel's ``s = 0.0; s += t`` loop."""
    e = "0.0"
    for t in terms:
        e = f"({e} + {t})"
    return e


def _rows(n: int) -> dict:
    nt = n * (n + 1) // 2
    return {"Pt": 0, "Ph": nt, "fb": 2 * nt, "var": 2 * nt + 1, "dep": 2 * nt + 2,
            "out": 2 * nt + 3, "act": 2 * nt + 4, "fail": 2 * nt + 5, "pcov": 2 * nt + 6,
            "total": 2 * nt + 10}


def _step(n: int) -> tuple[list[str], list[str]]:
    """The per-lane body of one step: (lines without the margin test, margin lines)."""
    R = _rows(n)
    p0, p1 = MARG
    body: list[str] = []
    o = body.append
    o(f"live = Z[{R['act']}, w] > 0.0 and Z[{R['fail']}, w] == 0.0")
    for a in range(n):
        for b in range(a + 1):
            o(f"pt{a}_{b} = Z[{R['Pt'] + _tri(a, b)}, w]")
            o(f"ph{a}_{b} = Z[{R['Ph'] + _tri(a, b)}, w]")
    # feedback cost tr(K'RK P^): sum over a, b of P^[a, b] KRK[b, a]
    o("c = " + _sum0(f"{_sym('ph', a, b)} * k{b}_{a}" for a in range(n) for b in range(n)))
    o(f"fb = Z[{R['fb']}, w]")
    o(f"Z[{R['fb']}, w] = fb + c if live else fb")
    # Pm = A P~ A' + G G': t = A P~, then the upper triangle of t A' + GG
    for a in range(n):
        for b in range(n):
            o(f"t{a}_{b} = " + _sum0(f"a{a}_{q} * {_sym('pt', q, b)}" for q in range(n)))
    for a in range(n):
        for b in range(a, n):
            o(f"pm{b}_{a} = (" + _sum0(f"t{a}_{q} * a{b}_{q}" for q in range(n))
              + f" + g{a}_{b})")
    # M = Acl P^ Acl' (the scalar kernel adds a zero matrix)
    for a in range(n):
        for b in range(n):
            o(f"t{a}_{b} = " + _sum0(f"c{a}_{q} * {_sym('ph', q, b)}" for q in range(n)))
    for a in range(n):
        for b in range(a, n):
            o(f"m{b}_{a} = (" + _sum0(f"t{a}_{q} * c{b}_{q}" for q in range(n)) + " + 0.0)")
    o(f"var = Z[{R['var']}, w]")
    margin = [
        f"sa = {_sym('m', p0, p0)} + {_sym('pm', p0, p0)}",
        f"sc = {_sym('m', p1, p1)} + {_sym('pm', p1, p1)}",
        f"sb = 0.5 * (({_sym('m', p0, p1)} + {_sym('pm', p0, p1)})"
        f" + ({_sym('m', p1, p0)} + {_sym('pm', p1, p0)}))",
        "lam = 0.5 * (sa + sc) + np.sqrt((0.5 * (sa - sc)) ** 2 + sb * sb)",
        f"var = var if Z[{R['dep']}, w] >= margin_sigma * np.sqrt(lam) else Z[{R['out']}, w]",
    ]
    body.append("#MARGIN")
    # Cholesky of S = Pm + var I (lower L)
    o("bad = False")
    for a in range(n):
        for b in range(a + 1):
            e = f"({_sym('pm', a, b)} + {'var' if a == b else '0.0'})"
            for q in range(b):
                e = f"({e} - l{a}_{q} * l{b}_{q})"
            if a == b:
                o(f"s = {e}")
                o("bad = bad or not (s > 0.0)")
                o(f"l{a}_{a} = np.sqrt(s)")
            else:
                o(f"l{a}_{b} = {e} / l{b}_{b}")
    # X = S^-1 Pm: forward then backward substitution, column by column
    for col in range(n):
        for a in range(n):
            e = _sym("pm", a, col)
            for q in range(a):
                e = f"({e} - l{a}_{q} * x{q}_{col})"
            o(f"x{a}_{col} = {e} / l{a}_{a}")
        for a in range(n - 1, -1, -1):
            e = f"x{a}_{col}"
            for q in range(a + 1, n):
                e = f"({e} - l{q}_{a} * x{q}_{col})"
            o(f"x{a}_{col} = {e} / l{a}_{a}")
    o("ok = live and not bad")
    o(f"Z[{R['fail']}, w] = 1.0 if (live and bad) else Z[{R['fail']}, w]")
    # P~+ = sym(var X); P^+ = sym(M + (Pm - P~+)), whose argument is exactly symmetric
    for a in range(n):
        for b in range(a + 1):
            o(f"u = 0.5 * (var * x{a}_{b} + var * x{b}_{a})")
            o(f"v = {_sym('m', a, b)} + ({_sym('pm', a, b)} - u)")
            o("v = 0.5 * (v + v)")
            o(f"ptn{a}_{b} = u if ok else pt{a}_{b}")
            o(f"phn{a}_{b} = v if ok else ph{a}_{b}")
            o(f"Z[{R['Pt'] + _tri(a, b)}, w] = ptn{a}_{b}")
            o(f"Z[{R['Ph'] + _tri(a, b)}, w] = phn{a}_{b}")
    for a, ma in enumerate(MARG):
        for b, mb in enumerate(MARG):
            o(f"Z[{R['pcov'] + 2 * a + b}, w] = ({_sym('phn', ma, mb)}"
              f" + {_sym('ptn', ma, mb)}) if ok else 0.0")
    return body, margin


def _kernel(n: int) -> str:
    R = _rows(n)
    nt = n * (n + 1) // 2
    body, margin = _step(n)
    lines = [
        f"def lanes{n}(P0, Pt0, T, noise_var, depth, out_var, margin_sigma, use_margin, marg,",
        "           A, Acl, GG, KRK, eidx):  # pragma: no cover - compiled",
        f'    """The constant-gain recursion for n = {n}, {WIDTH} pairs at a time (position',
        f'    = state entries {MARG}; ``marg`` and ``eidx`` are unused).  Same results as',
        '    ``kernels._propagate_core`` for exactly symmetric ``P0`` and ``Pt0``."""',
        "    N = P0.shape[0]",
        "    Tmax = noise_var.shape[1] - 1",
        f"    P_end = np.empty((N, {n}, {n}))",
        f"    Pt_end = np.empty((N, {n}, {n}))",
        "    fbo = np.zeros(N)",
        "    pcov = np.zeros((N, Tmax + 1, 2, 2))",
    ]
    o = lines.append
    for a in range(n):
        for b in range(n):
            o(f"    a{a}_{b} = A[0, 0, {a}, {b}]")
            o(f"    c{a}_{b} = Acl[0, 0, {a}, {b}]")
            o(f"    k{a}_{b} = KRK[0, 0, {a}, {b}]")
            if b >= a:
                o(f"    g{a}_{b} = GG[0, 0, {a}, {b}]")
    lines += [
        f"    Z = np.zeros(({R['total']}, {WIDTH}))",
        f"    for i0 in range(0, N, {WIDTH}):",
        f"        nb = min({WIDTH}, N - i0)",
        "        kmax = 0",
        "        for w in range(nb):",
        "            i = i0 + w",
        "            kmax = max(kmax, T[i])",
        f"            Z[{R['fail']}, w] = 0.0",
        f"            Z[{R['fb']}, w] = 0.0",
        f"            Z[{R['out']}, w] = out_var[i]",
        f"            for a in range({n}):",
        "                for b in range(a + 1):",
        f"                    Z[{R['Pt']} + a * (a + 1) // 2 + b, w] = Pt0[i, a, b]",
        f"                    Z[{R['Ph']} + a * (a + 1) // 2 + b, w] = P0[i, a, b] - Pt0[i, a, b]",
        "        for k in range(kmax):",
        "            for w in range(nb):",
        f"                Z[{R['var']}, w] = noise_var[i0 + w, k + 1]",
        f"                Z[{R['dep']}, w] = depth[i0 + w, k + 1]",
        f"                Z[{R['act']}, w] = 1.0 if k < T[i0 + w] else 0.0",
        "            for w in range(nb):",
    ]
    for line in body:
        if line == "#MARGIN":
            o("                if use_margin:")
            for m in margin:
                o("                    " + m)
        else:
            o("                " + line)
    lines += [
        "            for w in range(nb):",
        "                for j in range(4):",
        f"                    pcov[i0 + w, k + 1, j // 2, j % 2] = Z[{R['pcov']} + j, w]",
        "        for w in range(nb):",
        "            i = i0 + w",
        f"            fbo[i] = Z[{R['fb']}, w]",
        f"            failed = Z[{R['fail']}, w] != 0.0",
        f"            for a in range({n}):",
        f"                for b in range({n}):",
        "                    t = a * (a + 1) // 2 + b if a >= b else b * (b + 1) // 2 + a",
        "                    if failed:",
        "                        P_end[i, a, b] = np.nan",
        "                        Pt_end[i, a, b] = np.nan",
        "                    else:",
        f"                        P_end[i, a, b] = Z[{R['Ph']} + t, w] + Z[{R['Pt']} + t, w]",
        f"                        Pt_end[i, a, b] = Z[{R['Pt']} + t, w]",
        "    return P_end, Pt_end, fbo, pcov",
    ]
    assert nt > 0
    return "\n".join(lines) + "\n"


def source() -> str:
    """The text of :mod:`bbt.engine._lanes`."""
    head = ('"""Lane-parallel covariance recursions, GENERATED by '
            '``python -m bbt.engine.lanes_gen``: do not edit.\n\n'
            'See :mod:`bbt.engine.lanes_gen` for what they compute and why.\n"""\n'
            "# ruff: noqa: E501\n\n"
            "import numpy as np\n\n"
            f"DIMENSIONS = {DIMENSIONS!r}\nWIDTH = {WIDTH}\nMARG = {MARG!r}\n")
    return head + "".join("\n\n" + _kernel(n) for n in DIMENSIONS)


_OPS = {ast.Add: "add", ast.Sub: "add", ast.Mult: "mul", ast.Div: "div"}


def flops(n: int, margin: bool = False) -> dict:
    """Floating-point operations one lane executes per step, counted on the generated
    expressions: additions and subtractions (``add``), multiplications (``mul``),
    divisions (``div``), square roots (``sqrt``) and their ``total``; the sensing-margin
    test (``margin``) adds its own.  The conditional selections and integer bookkeeping are
    not counted."""
    body, margin_lines = _step(n)
    lines = [ln for ln in body if ln != "#MARGIN"] + (margin_lines if margin else [])
    counts = {"add": 0, "mul": 0, "div": 0, "sqrt": 0}
    for line in lines:
        for node in ast.walk(ast.parse(line)):
            if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
                counts[_OPS[type(node.op)]] += 1
            elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
                counts["mul"] += 1              # x ** 2
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                  and node.func.attr == "sqrt"):
                counts["sqrt"] += 1
    counts["total"] = sum(counts.values())
    return counts


if __name__ == "__main__":
    print(source(), end="")
