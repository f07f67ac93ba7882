"""The filter's covariance propagation: the sparse products against the dense formula."""

import numpy as np
import pytest

from libeamsnet.nav import kernel
from libeamsnet.nav.config import FilterConfig
from libeamsnet.nav.ekf import model
from libeamsnet.nav.strapdown import mm, new_state


def skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def propagated_state(n_nav: int, n_pseudo: int, seed: int = 0):
    """A state with a random SPD covariance and one covariance step's sums (T = 0.1 s) accumulated."""
    rng = np.random.default_rng(seed)
    n = n_nav + n_pseudo
    L = rng.normal(size=(n, n))
    P0 = L @ L.T * 1e-3 + np.eye(n) * 1e-4
    st = new_state(np.eye(3), np.zeros(3), P0, rng.normal(size=3) * 1e-4)
    kernel.phi_pattern(st, n_nav)
    T = 0.1
    C = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    st.acc[0] = T
    st.acc[1:10] = (C * T).ravel()
    st.acc[10:13] = rng.normal(size=3) * T
    st.ptau[:n_pseudo] = rng.choice([np.inf, 30.0], size=n_pseudo)
    st.pq[:n_pseudo] = rng.uniform(1e-4, 1e-2, size=n_pseudo)
    return st, P0.copy(), C, st.acc[10:13] / T, T


def dense_reference(st, P0, C, f, T, m):
    """Phi P Phi^T + Q T with Phi = I + F T + (F T)^2 / 2 (kernel.cov_propagate's docstring), numpy."""
    n, a = P0.shape[0], m.n_nav
    F = np.zeros((a, a))
    F[0:3, 0:3] = -skew(st.w)
    F[0:3, 9:12] = -C
    F[3:6, 0:3] = -skew(f)
    F[3:6, 6:9] = -C
    if a > 12:
        F[0:3, 12:14] = -np.eye(3)[:, :2]
    Phi = np.eye(n)
    Phi[:a, :a] += F * T + F @ F * T * T / 2
    decay = np.exp(-T / st.ptau[: n - a])
    Phi[a:, a:] = np.diag(decay)
    P = Phi @ P0 @ Phi.T
    q = np.repeat(m.qd[:4], 3) * T
    P[np.arange(12), np.arange(12)] += q
    P[np.arange(a, n), np.arange(a, n)] += st.pq[: n - a] * (1 - decay**2)
    return P


@pytest.mark.parametrize("leveling, n_pseudo", [(False, 0), (True, 0), (False, 6), (True, 4)])
def test_cov_propagate_equals_the_dense_formula(leveling, n_pseudo):
    m = model(FilterConfig(), leveling=leveling)
    st, P0, C, f, T = propagated_state(m.n_nav, n_pseudo)
    want = dense_reference(st, P0, C, f, T, m)
    kernel.cov_propagate(st, m)
    np.testing.assert_allclose(st.P, want, rtol=1e-9, atol=1e-15)
    assert st.acc[0] == 0.0


def dense_loop_reference(st, P0, T, m):
    """The propagation with dense loop products (strapdown.mm) on the kernel's own Phi: the sums the sparse
    version must reproduce to the last bit."""
    n, a = P0.shape[0], m.n_nav
    Phi = st.Phi.copy()
    f = np.exp(-T / st.ptau[: n - a])
    Q = np.empty((n, n))
    mm(Phi[:a, :a].copy(), P0[:a].copy(), Q[:a])
    Q[a:] = P0[a:] * f[:, None]
    P = np.empty((n, n))
    right = np.empty((n, a))
    mm(Q[:, :a].copy(), Phi[:a, :a].T.copy(), right)
    P[:, :a] = right
    P[:, a:] = Q[:, a:] * f
    P[np.arange(a, n), np.arange(a, n)] += st.pq[: n - a] * (1.0 - f * f)
    for i, q in enumerate(m.qd[:4]):
        P[np.arange(3 * i, 3 * i + 3), np.arange(3 * i, 3 * i + 3)] += q * T
    return P


@pytest.mark.parametrize("leveling, n_pseudo", [(False, 0), (True, 6)])
def test_sparse_products_are_bit_for_bit_the_dense_loop(leveling, n_pseudo):
    """Skipping Phi's structural zeros keeps every sum's order: equal to the dense loops to the last bit."""
    m = model(FilterConfig(), leveling=leveling)
    st, P0, C, f, T = propagated_state(m.n_nav, n_pseudo, seed=1)
    kernel.cov_propagate(st, m)
    want = dense_loop_reference(st, P0, T, m)
    assert np.array_equal(st.P, want)
    # the pattern covers every entry transition writes
    n = st.P.shape[0]
    mask = np.zeros((n, n), dtype=bool)
    for i in range(n):
        mask[i, st.nz[i, 1 : 1 + st.nz[i, 0]]] = True
    assert not st.Phi[~mask].any()
