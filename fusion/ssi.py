"""Covariance-driven stochastic subspace identification (SSI-cov) of one channel.

The method is Peeters & De Roeck, "Reference-based stochastic subspace
identification for output-only modal analysis", Mech. Syst. Signal Process.
13(6), 1999 (section 3; also Brincker & Ventura, "Introduction to Operational
Modal Analysis", Wiley 2015, section 9.4). A structure in ambient response is
a stochastic state-space system ``x[k+1] = A x[k] + w``, ``y[k] = C x[k] + v``;
its output correlations are ``R_j = E[y[k+j] y[k]] = C A^(j-1) G`` for
``j >= 1``. Stacked into the block Toeplitz matrix ``T[a, b] = R[i + a - b]``
(``a, b = 0..i-1``), they factor as ``T = O Gamma``: observability times
reversed controllability. The SVD of T gives ``O = U_n S_n^(1/2)`` for any
model order n (for one channel T with its columns reversed is the Hankel matrix
``R[1 + a + b]``, symmetric: its eigenvectors, by decreasing |eigenvalue|, are T's
left singular vectors, and a symmetric eigensolver takes half an SVD's time), ``C`` is its first row and ``A`` solves ``O[:-1] A = O[1:]``
(the shift structure). The eigenvalues ``mu`` of A are discrete poles;
``lambda = ln(mu) fs`` the continuous ones, with natural frequency
``|lambda| / 2 pi`` and damping ratio ``-Re(lambda) / |lambda|``.

The same correlations of a free decay or a forced burst are sums of the same
decaying cosines, so the identifier serves those records too.

One channel carries one row per lag, so an order-n model needs at least
n block rows. Noise and the record's finite length make some poles spurious;
they move when the order changes, while a structural pole stays put. A pole
is *stable* when the model one order step below has a pole within
``freq_tol`` (relative) in frequency and ``damping_tol`` (relative) in damping
(the stabilisation diagram's criteria, Peeters & De Roeck 1999 section 4).
Pure numpy: no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft
from scipy import linalg

from .errors import FusionError


@dataclass(frozen=True)
class Poles:
    """Physical poles (one of each conjugate pair) of every model order tried, flattened."""

    order: np.ndarray  # model order of each pole
    freq_hz: np.ndarray  # undamped natural frequency
    damping: np.ndarray  # damping ratio (fraction of critical)
    stable: np.ndarray  # bool: matched by a pole of the previous order (see module docstring)
    orders: tuple[int, ...]  # the orders tried
    # bool: matched in frequency alone (``freq_tol``), whatever its damping did: a weak mode's
    # damping wanders between orders before its frequency does
    freq_stable: np.ndarray


def correlations(y: np.ndarray, n_lags: int) -> np.ndarray:
    """Unbiased output correlations ``R_0 .. R_n_lags`` of a zero-mean series (FFT, zero-padded)."""
    y = np.asarray(y, dtype=float)
    n = len(y)
    if n_lags >= n // 2:
        raise FusionError(f"{n_lags} correlation lags need more than {2 * n_lags} samples, got {n}")
    nfft = sfft.next_fast_len(2 * n)
    spec = sfft.rfft(y, nfft)
    r = sfft.irfft(spec * np.conj(spec), nfft)[:n_lags + 1]
    return r / (n - np.arange(n_lags + 1))


def block_toeplitz(r: np.ndarray, block_rows: int) -> np.ndarray:
    """``T[a, b] = R[i + a - b]`` for one channel (needs lags 1 .. 2i - 1)."""
    i = block_rows
    if len(r) < 2 * i:
        raise FusionError(f"{i} block rows need {2 * i - 1} correlation lags, got {len(r) - 1}")
    a = np.arange(i).reshape(-1, 1)
    b = np.arange(i).reshape(1, -1)
    return r[i + a - b]


def left_singular_vectors(t: np.ndarray) -> np.ndarray:
    """``U`` of the SVD of one channel's block Toeplitz matrix ``t`` (columns by decreasing
    singular value), from the symmetric eigenproblem of ``t`` with its columns reversed (the
    Hankel matrix ``R[1 + a + b]``): ``|eigenvalue|`` is the singular value, the eigenvector
    the singular vector (up to its sign, which leaves every model's poles as they are)."""
    h = np.ascontiguousarray(t[:, ::-1])
    if not np.array_equal(h, h.T):  # not one channel's: the general SVD
        return np.linalg.svd(t)[0]
    w, q = np.linalg.eigh(h)
    return q[:, np.argsort(-np.abs(w), kind="stable")]


def _poles_of_order(q_t_u2: np.ndarray, r_up: np.ndarray, n: int, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    # O_n = U_n S_n^(1/2); the shift structure O_n[:-1] A = O_n[1:] in the basis U_n gives a
    # matrix similar to A (same eigenvalues). Its least-squares solution for the first n
    # columns uses the first n columns of one QR of U[:-1] (Q_n, R_n[:n, :n]): no new
    # factorisation per order.
    a_mat = linalg.solve_triangular(r_up[:n, :n], q_t_u2[:n, :n])
    mu = np.linalg.eigvals(a_mat)
    mu = mu[(np.imag(mu) > 0) & (np.abs(mu) > 0)]
    lam = np.log(mu) * fs_hz
    wn = np.abs(lam)
    return wn / (2.0 * np.pi), -np.real(lam) / wn


def ssi_cov(y: np.ndarray, fs_hz: float, *, block_rows: int, orders: range | tuple[int, ...],
            freq_tol: float = 0.01, damping_tol: float = 0.05, min_damping: float = -0.002,
            max_damping: float = 0.2, r: np.ndarray | None = None) -> Poles:
    """Poles of every model order in ``orders`` (ascending) from the series ``y`` at ``fs_hz``.

    ``r``: its correlations if the caller has them (lags 0 .. 2 block_rows).
    Poles with damping outside (min_damping, max_damping) are not physical (a
    growing or an overdamped pole) and are left out before the stability check;
    ``min_damping`` is a little below zero because a steady sine (a forced
    response) is a pole of zero damping, estimated either side of it by noise.
    The damping criterion is relative to at least 1 % damping, so such a pole
    can be stable.
    """
    orders = tuple(int(o) for o in orders)
    if not orders or min(orders) < 2 or max(orders) > block_rows:
        raise FusionError(f"model orders must lie in [2, {block_rows}] (block rows), got {orders}")
    if r is None:
        r = correlations(y, 2 * block_rows)
    t = block_toeplitz(r, block_rows)
    u = left_singular_vectors(t)
    nmax = max(orders)
    q, r_up = np.linalg.qr(u[:-1, :nmax])
    q_t_u2 = q.T @ u[1:, :nmax]
    out_o, out_f, out_z, out_st, out_fst = [], [], [], [], []
    prev_f = prev_z = np.empty(0)
    for n in orders:
        f, z = _poles_of_order(q_t_u2, r_up, n, fs_hz)
        keep = (z > min_damping) & (z < max_damping)
        f, z = f[keep], z[keep]
        stable = np.zeros(len(f), bool)
        f_stable = np.zeros(len(f), bool)
        if len(prev_f) and len(f):
            # each pole against its nearest in frequency of the order below
            df = np.abs(prev_f[None, :] - f[:, None]) / f[:, None]
            j = np.argmin(df, axis=1)
            k = np.arange(len(f))
            f_stable = df[k, j] < freq_tol
            stable = f_stable & (np.abs(prev_z[j] - z) < damping_tol * np.maximum(z, 0.01))
        out_o.append(np.full(len(f), n))
        out_f.append(f)
        out_z.append(z)
        out_st.append(stable)
        out_fst.append(f_stable)
        prev_f, prev_z = f, z
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.empty(0, dt)  # noqa: E731
    return Poles(cat(out_o, int), cat(out_f, float), cat(out_z, float), cat(out_st, bool), orders,
                 cat(out_fst, bool))
