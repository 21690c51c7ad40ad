"""lti.recursion against the plain Python loop x(k+1) = A x(k) + w(k), on seeded matrices of every kind the
closed loops produce (eigenvalues at and near 1, repeated, complex, non-normal), and against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from motorbench.errors import ParameterError
from motorbench.lti import recursion, varying_recursion


def python_loop(A: np.ndarray, x0: np.ndarray, w: np.ndarray) -> np.ndarray:
    out = np.empty((len(w) + 1, len(x0)))
    out[0] = x = np.array(x0, dtype=float)
    for k in range(len(w)):
        x = A @ x + w[k]
        out[k + 1] = x
    return out


def relative_gap(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("m", [1, 2, 3, 4, 6])
def test_random_stable_matrices_match_the_loop(m):
    rng = np.random.default_rng(100 + m)
    for _ in range(3):
        A = rng.normal(size=(m, m))
        A *= rng.uniform(0.5, 0.999) / np.max(np.abs(np.linalg.eigvals(A)))  # spectral radius < 1
        w, x0 = rng.normal(size=(5000, m)), rng.normal(size=m)
        assert relative_gap(recursion(A, x0, w), python_loop(A, x0, w)) < 1e-12


def test_integrators_and_eigenvalues_near_one_at_1_ms():
    """A motor-like loop at Ts = 1 ms: a pure integrator (eigenvalue exactly 1), slow modes 1 - 1e-4 and a
    lightly damped complex pair; 50 000 samples, over which the integrator wanders far from its start."""
    Ac = np.array([[0.0, 1.0, 0.0, 0.0],
                   [0.0, -0.1, 2.0, 0.0],
                   [0.0, 0.0, -3.0, 40.0],
                   [0.0, 0.0, -40.0, -3.0]])
    A = expm(Ac * 1e-3)
    rng = np.random.default_rng(7)
    w, x0 = rng.normal(size=(50_000, 4)) * 1e-3, np.array([1.0, -2.0, 0.5, 0.0])
    assert np.max(np.abs(np.linalg.eigvals(A))) == pytest.approx(1.0, abs=1e-12)
    assert relative_gap(recursion(A, x0, w), python_loop(A, x0, w)) < 1e-11


def test_repeated_eigenvalues_jordan_block():
    lam = 0.999
    A = np.array([[lam, 1.0, 0.0], [0.0, lam, 1.0], [0.0, 0.0, lam]])  # defective: one eigenvector
    rng = np.random.default_rng(3)
    w, x0 = rng.normal(size=(20_000, 3)), rng.normal(size=3)
    assert relative_gap(recursion(A, x0, w), python_loop(A, x0, w)) < 1e-11


def test_non_normal_matrix_with_transient_growth():
    """||A^k|| grows to ~1e3 before it decays: the loop and the recursion agree to round-off of that size."""
    A = np.array([[0.95, 50.0, 0.0], [0.0, 0.9, 50.0], [0.0, 0.0, 0.8]])
    rng = np.random.default_rng(4)
    w, x0 = rng.normal(size=(5000, 3)), rng.normal(size=3)
    assert max(np.linalg.norm(np.linalg.matrix_power(A, k), 2) for k in range(200)) > 1e3
    assert relative_gap(recursion(A, x0, w), python_loop(A, x0, w)) < 1e-10


def test_free_response_is_the_matrix_power():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(3, 3))
    A *= 0.99 / np.max(np.abs(np.linalg.eigvals(A)))
    x0 = rng.normal(size=3)
    x = recursion(A, x0, np.zeros((60, 3)))
    for k in (0, 1, 17, 60):
        np.testing.assert_allclose(x[k], np.linalg.matrix_power(A, k) @ x0, rtol=0, atol=1e-13 * np.abs(x0).max())


def test_scalar_recursion_is_the_loop_to_the_last_bits():
    """One state: no similarity transform, only the bidiagonal solve (the loop in BLAS; fused multiply-adds may
    round differently)."""
    rng = np.random.default_rng(6)
    a, w = 0.9995, rng.normal(size=(3000, 1))
    assert relative_gap(recursion(np.array([[a]]), np.array([0.3]), w), python_loop(np.array([[a]]), [0.3], w)) < 1e-15


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_short_records(n):
    A, x0 = np.array([[0.5, 0.1], [0.0, 0.2]]), np.array([1.0, 2.0])
    w = np.ones((n, 2))
    out = recursion(A, x0, w)
    assert out.shape == (n + 1, 2)
    np.testing.assert_allclose(out, python_loop(A, x0, w), rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize(("A", "x0", "w", "words"), [
    (np.ones((2, 3)), np.zeros(2), np.zeros((4, 2)), "square"),
    (np.ones((0, 0)), np.zeros(0), np.zeros((4, 0)), "square"),
    (np.eye(2), np.zeros(3), np.zeros((4, 2)), "x0 must have shape (2,)"),
    (np.eye(2), np.zeros(2), np.zeros((4, 3)), "w must have shape (n, 2)"),
    (np.eye(2), np.zeros(2), np.zeros(4), "w must have shape (n, 2)"),
    (np.eye(2) * 1j, np.zeros(2), np.zeros((4, 2)), "A must be an array of real numbers"),
    (np.eye(2), np.zeros(2), np.full((4, 2), np.nan), "w must be finite"),
    (np.eye(2), np.array([np.inf, 0.0]), np.zeros((4, 2)), "x0 must be finite"),
    (np.eye(2), np.array(["a", "b"]), np.zeros((4, 2)), "x0 must be an array of real numbers"),
])
def test_bad_input_is_one_clear_error(A, x0, w, words):
    with pytest.raises(ParameterError, match=None) as info:
        recursion(A, x0, w)
    assert words in str(info.value)


def python_varying_loop(F: np.ndarray, x0: np.ndarray, g: np.ndarray) -> np.ndarray:
    out = np.empty((len(g) + 1, len(x0)))
    out[0] = x = np.array(x0, dtype=float)
    for k in range(len(g)):
        x = F[k] @ x + g[k]
        out[k + 1] = x
    return out


@pytest.mark.parametrize("m", [1, 2, 3, 5, 8])
def test_time_varying_recursion_matches_the_loop(m):
    """A converging sequence F_k (a Kalman filter's error dynamics: F_k -> F), eigenvalues up to 0.999."""
    rng = np.random.default_rng(200 + m)
    F_end = rng.normal(size=(m, m))
    F_end *= 0.999 / np.max(np.abs(np.linalg.eigvals(F_end)))
    n = 20_000
    decay = np.exp(-np.arange(n) / 3000.0)[:, None, None]
    F = F_end[None] * (1.0 - 0.3 * decay) + 0.05 * decay * rng.normal(size=(n, m, m))
    g, x0 = rng.normal(size=(n, m)), rng.normal(size=m)
    assert relative_gap(varying_recursion(F, x0, g), python_varying_loop(F, x0, g)) < 1e-12


def test_time_varying_recursion_with_a_constant_matrix_is_the_invariant_one():
    rng = np.random.default_rng(8)
    A = rng.normal(size=(4, 4))
    A *= 0.995 / np.max(np.abs(np.linalg.eigvals(A)))
    w, x0 = rng.normal(size=(3000, 4)), rng.normal(size=4)
    assert relative_gap(varying_recursion(np.broadcast_to(A, (3000, 4, 4)), x0, w), recursion(A, x0, w)) < 1e-12


@pytest.mark.parametrize("n", [0, 1, 2])
def test_time_varying_short_records(n):
    F = np.array([[[0.5, 0.1], [0.0, 0.2]]]) * (np.arange(n) + 1.0)[:, None, None]
    out = varying_recursion(F, np.array([1.0, 2.0]), np.ones((n, 2)))
    np.testing.assert_allclose(out, python_varying_loop(F, [1.0, 2.0], np.ones((n, 2))), rtol=1e-15)


@pytest.mark.parametrize(("F", "x0", "g", "words"), [
    (np.ones((3, 2, 3)), np.zeros(2), np.zeros((3, 2)), "stack of square matrices"),
    (np.ones((2, 2)), np.zeros(2), np.zeros((3, 2)), "stack of square matrices"),
    (np.ones((3, 2, 2)), np.zeros(3), np.zeros((3, 2)), "x0 must have shape (2,)"),
    (np.ones((3, 2, 2)), np.zeros(2), np.zeros((4, 2)), "g must have shape (3, 2)"),
    (np.full((3, 2, 2), np.nan), np.zeros(2), np.zeros((3, 2)), "F must be finite"),
])
def test_time_varying_bad_input(F, x0, g, words):
    with pytest.raises(ParameterError) as info:
        varying_recursion(F, x0, g)
    assert words in str(info.value)
