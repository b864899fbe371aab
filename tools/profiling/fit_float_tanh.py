#!/usr/bin/python3
"""Fits the float batches' tanh (include/beliefdrive/math/scalar.h, math::detail::RationalTanh).

tanh(x) ~ x p(x^2) / q(x^2) on [0, c], p(0) = q(0) = 1, clamped to [-c, c] beyond: minimax in
absolute error by the differential-correction linear programmes (scipy's HiGHS) on a grid, for
each clamp c on a grid; the clamp whose coefficients, rounded to float and evaluated in float by
Horner, give the smallest error on [0, 20] wins. Prints the coefficients (highest power first, as
math::detail::ClampedOddOverEven takes them) for tanh and for the logistic as 1/2 + tanh(x/2)/2.

    /usr/bin/python3 tools/profiling/fit_float_tanh.py [--p 3] [--q 3]
"""
import argparse

import numpy as np
from scipy.optimize import linprog


def fit(p, q, c, n=6000, iters=40):
    x = np.linspace(1e-3, c, n)
    f = np.tanh(x)
    s = x * x
    num_basis = np.vstack([x * s**k for k in range(p + 1)]).T
    den_basis = np.vstack([s**k for k in range(q + 1)]).T
    den = np.ones_like(x)
    best = None
    for _ in range(iters):
        # Unknowns a1..ap, b1..bq, t: minimise t with |N - f D| <= t D_previous.
        m = np.hstack([num_basis[:, 1:], -(f[:, None] * den_basis[:, 1:])])
        r0 = num_basis[:, 0] - f
        nv = p + q + 1
        cost = np.zeros(nv)
        cost[-1] = 1.0
        a_ub = np.vstack([np.hstack([m, -den[:, None]]), np.hstack([-m, -den[:, None]])])
        b_ub = np.concatenate([-r0, r0])
        res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * (nv - 1) + [(0, None)], method="highs")
        if not res.success:
            break
        a = np.concatenate([[1.0], res.x[:p]])
        b = np.concatenate([[1.0], res.x[p:p + q]])
        den = den_basis @ b
        if np.min(den) <= 0:
            break
        err = np.max(np.abs(num_basis @ a / den - f))
        if best is None or err < best[0]:
            best = (err, a.copy(), b.copy())
    return best


def float_error(a, b, c):
    x = np.linspace(0, 20, 400001).astype(np.float32)
    xc = np.minimum(x, np.float32(c))
    s = xc * xc
    num = np.full_like(s, np.float32(a[-1]))
    for k in a[-2::-1].astype(np.float32):
        num = num * s + k
    den = np.full_like(s, np.float32(b[-1]))
    for k in b[-2::-1].astype(np.float32):
        den = den * s + k
    r = xc * num / den
    return np.max(np.abs(r.astype(np.float64) - np.tanh(x.astype(np.float64)))), float(r.max())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--p", type=int, default=3, help="degree of p in x^2")
    ap.add_argument("--q", type=int, default=3, help="degree of q in x^2")
    args = ap.parse_args()
    results = []
    for c in np.linspace(5.5, 9.0, 36):
        fitted = fit(args.p, args.q, c)
        if fitted is None:
            continue
        _, a, b = fitted
        err, top = float_error(a, b, c)
        results.append((err, c, a, b, top))
    err, c, a, b, top = min(results, key=lambda r: r[0])
    fmt = lambda v: ", ".join("%.17gf" % x for x in v[::-1])
    print("tanh: clamp %.4g, float absolute error %.3g, largest value %.9f" % (c, err, top))
    print("  p: {%s}" % fmt(a))
    print("  q: {%s}" % fmt(b))
    # 1/2 tanh(x/2) = x sum(a_k / 4^(k+1) x^2k) / sum(b_k / 4^k x^2k)
    k = np.arange(len(a))
    print("logistic - 1/2: clamp %.4g, absolute error %.3g" % (2 * c, err / 2))
    print("  p: {%s}" % fmt(a / 4.0 ** (k + 1)))
    print("  q: {%s}" % fmt(b / 4.0 ** np.arange(len(b))))


if __name__ == "__main__":
    main()
