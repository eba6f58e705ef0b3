"""Lean equivalents of the scipy calls ``lowpass.lowpass_runs`` makes once per run of a series.

A series with gaps has tens of runs, most of them under a second, so scipy's per-call checks
(``butter``'s pole-zero pairing, ``CubicSpline``'s input preparation, ``sosfiltfilt``'s
padding and initial conditions) cost far more than the arithmetic. These functions do the
same floating-point operations in the same order and call the same compiled routines
(LAPACK ``dgtsv``, scipy's ``sosfilt`` loop), so their results are bit-identical to
``scipy.signal.butter(2, wn, output="sos")``, ``scipy.interpolate.CubicSpline(x, y)(xnew)``
(not-a-knot ends; many runs in one solve) and ``scipy.signal.sosfiltfilt(sos, x)``;
tests/metrics/test_runfilter.py compares them bit for bit with scipy.

Pure numpy + scipy: no I/O.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.linalg import lapack
from scipy.signal import sosfilt

try:  # the loop behind scipy.signal.sosfilt; the public function is the fallback (same numbers)
    from scipy.signal._sosfilt import _sosfilt
except ImportError:  # pragma: no cover - another scipy layout
    _sosfilt = None

# scipy.signal.buttap(2)'s poles: -exp(i pi m / (2 N)), m = -1, 1
_POLES2 = -np.exp(1j * np.pi * np.arange(-1, 2, 2, dtype=np.float64) / (2 * 2))
_B_ONES = np.array([1.0, 2.0, 1.0])
# sosfiltfilt's default odd padding of one section with non-zero b2 and a2: 3 * (2 + 1)
_PADLEN = 9


@lru_cache(maxsize=4096)
def butter2(wn: float) -> tuple[np.ndarray, np.ndarray]:
    """(sos float64 (1, 6), zi float64 (1, 2)) of a 2nd-order digital Butterworth low-pass at
    ``wn`` (fraction of Nyquist, 0 < wn < 1): ``butter(2, wn, output="sos")`` and its
    ``sosfilt_zi``. Cached per ``wn``: callers must not modify them (scipy's sosfilt needs
    writeable arrays, so they are not marked read-only)."""
    if not 0.0 < wn < 1.0:
        raise ValueError(f"a digital cut-off must be 0 < wn < 1, got {wn!r}")
    # iirfilter: pre-warp (fs = 2), lp2lp_zpk, bilinear_zpk (fs2 = 4)
    wo = float(2 * 2.0 * np.tan(np.pi * np.asarray(wn, dtype=np.float64) / 2.0))
    p = wo * _POLES2
    k = 1.0 * wo**2
    p_z = (4.0 + p) / (4.0 - p)
    k_z = k * np.real(np.prod(4.0 - np.zeros(0)) / np.prod(4.0 - p))
    # zpk2sos: _cplxreal's averaged pair (one pole of each sign of imaginary part, so its
    # sort changes nothing), one section b = poly(-1, -1) = [1, 2, 1], a = poly(p1, conj(p1));
    # poly's first convolution, by [1], is exact: a = [1, -p1] * [1, -conj(p1)]
    p1 = ((p_z[p_z.imag > 0] + p_z[p_z.imag < 0].conj()) / 2)[0]
    one = np.ones_like(p1)
    a = np.convolve(np.stack((one, -p1)), np.stack((one, -p1.conj())), mode="full")
    sos = np.zeros((1, 6))
    sos[0, :3] = _B_ONES
    sos[0, 3:] = np.real(a)
    sos[0][:3] *= np.asarray(k_z).real
    return sos, _sosfilt_zi1(sos)


def _sosfilt_zi1(sos: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt_zi`` of one section (lfilter_zi: (I - companion(a)^T) zi = B)."""
    b, a = sos[0, :3], sos[0, 3:]
    if a[0] != 1.0:
        b, a = b / a[0], a / a[0]
    comp = np.zeros((2, 2))
    comp[0] = -a[1:] / (1.0 * a[0:1])
    comp[1, 0] = 1
    zi = np.empty((1, 2))
    zi[0] = 1.0 * np.linalg.solve(np.eye(2) - comp.T, b[1:] - a[1:] * b[0])
    return zi


def filtfilt_odd(sos: np.ndarray, zi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfiltfilt(sos, x)`` of a one-section ``sos`` (1, 6) whose steady-state
    initial conditions are ``zi`` (1, 2) (``butter2``): zero-phase, odd padding of 9 samples.

    x float64 (n,), n > 9; returns float64 (n,).

    Raises:
        ValueError: x not longer than the padding.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] <= _PADLEN:
        raise ValueError(f"The length of the input vector x must be greater than padlen, which is {_PADLEN}.")
    ext = np.concatenate((2 * x[0:1] - x[_PADLEN:0:-1], x, 2 * x[-1:] - x[-2:-(_PADLEN + 2):-1]))
    y = _sosfilt_one(sos, ext, zi * ext[0:1])
    y = _sosfilt_one(sos, y[::-1], zi * y[-1:])
    return y[::-1][_PADLEN:-_PADLEN]


def _sosfilt_one(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt(sos, x, zi=zi)[0]`` of a 1-D float64 x and zi (1, 2): the same
    compiled loop, without the public function's axis handling (~10x its cost on a short run)."""
    if _sosfilt is None:
        return sosfilt(sos, x, zi=zi)[0]
    y = np.array(x, dtype=np.float64, order="C").reshape(1, -1)
    _sosfilt(sos, y, np.array(zi, dtype=np.float64, order="C").reshape(1, 1, 2))
    return y.reshape(-1)


def spline_runs(x: np.ndarray, y: np.ndarray, bounds: np.ndarray, at: np.ndarray, at_bounds: np.ndarray) -> np.ndarray:
    """``CubicSpline(x[r], y[r])(at[r])`` for every run r at once, bit for bit.

    x, y float64 (n,): the runs' knots and values one after the other, run r being
    ``bounds[r]:bounds[r + 1]`` (>= 4 knots, x strictly ascending inside a run); at float64
    (m,) the points of run r at ``at_bounds[r]:at_bounds[r + 1]``, inside that run's knots.
    bounds, at_bounds int (n_runs + 1,). Returns float64 (m,).

    The runs' tridiagonal systems are solved as one block-diagonal system: between two blocks
    the couplings are 0, so ``dgtsv``'s elimination and back-substitution there multiply by 0
    and each block gets the numbers it gets alone.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    first, last = np.asarray(bounds[:-1]), np.asarray(bounds[1:]) - 1
    if np.any(last - first < 3):
        raise ValueError("a not-a-knot spline here needs >= 4 knots per run")
    n = x.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):  # the intervals between runs are not used
        dx = np.diff(x)
        slope = np.diff(y) / dx
    diag = np.empty(n)
    diag[1:-1] = 2 * (dx[:-1] + dx[1:])
    upper = np.empty(n - 1)  # superdiagonal of rows 0..n-2
    upper[1:] = dx[:-1]
    lower = np.empty(n - 1)  # subdiagonal of rows 1..n-1
    lower[:-1] = dx[1:]
    b = np.empty(n)
    with np.errstate(invalid="ignore", over="ignore"):
        b[1:-1] = 3 * (dx[1:] * slope[:-1] + dx[:-1] * slope[1:])
    # the not-a-knot rows of each run, in CubicSpline's order of operations; its squares are
    # scalar powers (libm's pow, not always x * x), so they stay scalar here
    f, j = first, last
    diag[f], diag[j] = dx[f + 1], dx[j - 2]
    upper[f], lower[j - 1] = x[f + 2] - x[f], x[j] - x[j - 2]
    sq_f = np.array([dx[i] ** 2 for i in f.tolist()])
    sq_j = np.array([dx[i - 1] ** 2 for i in j.tolist()])
    d = x[f + 2] - x[f]
    b[f] = ((dx[f] + 2 * d) * dx[f + 1] * slope[f] + sq_f * slope[f + 1]) / d
    d = x[j] - x[j - 2]
    b[j] = (sq_j * slope[j - 2] + (2 * d + dx[j - 1]) * dx[j - 2] * slope[j - 1]) / d
    upper[last[:-1]] = 0.0  # no coupling between runs
    lower[last[:-1]] = 0.0
    *_, s, info = lapack.dgtsv(lower, diag, upper, b.reshape(n, 1), 1, 1, 1, 1)
    if info != 0:
        raise np.linalg.LinAlgError("singular matrix" if info > 0 else f"dgtsv: illegal argument {-info}")
    s = s.reshape(n)
    with np.errstate(invalid="ignore", over="ignore"):
        t = (s[:-1] + s[1:] - 2 * slope) / dx
        c = np.stack((t / dx, (slope - s[:-1]) / dx - t, s[:-1], y[:-1]))
    # each point's interval, as PPoly finds it inside its run
    i = np.empty(np.asarray(at).shape[0], dtype=np.intp)
    for r, (a0, a1) in enumerate(zip(at_bounds[:-1], at_bounds[1:], strict=True)):
        k0, k1 = int(bounds[r]), int(bounds[r + 1])
        i[a0:a1] = k0 + np.clip(np.searchsorted(x[k0:k1], at[a0:a1], side="right") - 1, 0, k1 - k0 - 2)
    return _horner_as_ppoly(x, c, i, np.asarray(at, dtype=np.float64))


def _horner_as_ppoly(x: np.ndarray, c: np.ndarray, i: np.ndarray, at: np.ndarray) -> np.ndarray:
    s = at - x[i]
    res = 0.0 + c[3, i]
    res = res + c[2, i] * s
    z = s * s
    res = res + c[1, i] * z
    return res + c[0, i] * (z * s)
