"""Controller and observer design with the checks live tuning needs.

Every function here is pure and raises :class:`DesignError` with one clear message per case,
so a student's numbers from the console are either designed or rejected with a reason:

==========================  ================================================================
code                        case
==========================  ================================================================
``non_finite``              NaN or infinity in a matrix or pole
``shape``                   a matrix or pole list of the wrong size
``q_not_psd``               Q not symmetric positive semidefinite
``r_not_pd``                R not symmetric positive definite
``not_stabilisable``        (A, B) has an unstable mode B cannot reach
``unobservable``            (A, C) has an unobservable mode (y = (e, p) has rank 4)
``unstable``                the closed loop or observer has a pole with Re >= 0
``pole_multiplicity``       a pole repeated more often than rank(B) (or rank(C)) allows
``pole_conjugate``          a complex pole without its conjugate
``placement``               pole placement did not converge or missed the poles asked for
``singular_reference``      C (BK - A)^-1 B is singular: no reference gain P exists
==========================  ================================================================
"""

from __future__ import annotations

import warnings
from collections import Counter

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.errors import LabError

Array = NDArray[np.float64]
CArray = NDArray[np.complex128]
PLACE_RTOL = 1e-6   # relative accuracy a placed pole must reach
# scipy's robustness iterations: they refine eigenvector conditioning, not the poles (which are
# checked below), and each costs milliseconds that a live retune cannot spare
PLACE_MAXITER = 1


class DesignError(LabError, ValueError):
    """A design was rejected; ``code`` names the case (one of :data:`backend.errors.CODES`), ``field``
    the configuration entry."""

    code = "unstable"

    def __init__(self, code: str, message: str, field: str = "") -> None:
        super().__init__(message, field, code, shown=f"{field}: {message}" if field else message)
        self.reason = message


def as_matrix(value: ArrayLike, n: int, field: str) -> Array:
    """A weight given as a diagonal (length n) or a full (n, n) matrix, checked finite."""
    try:
        M = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise DesignError("shape", f"expected numbers, got {value!r}", field) from None
    if M.ndim == 1 and M.shape == (n,):
        M = np.diag(M)
    if M.shape != (n, n):
        raise DesignError("shape", f"expected {n} diagonal entries or a {n}x{n} matrix, "
                          f"got shape {M.shape}", field)
    check_finite(M, field)
    return M


def check_finite(M: ArrayLike, field: str) -> None:
    if not np.all(np.isfinite(np.asarray(M))):
        raise DesignError("non_finite", "contains NaN or infinity", field)


def check_q(Q: Array, field: str = "Q") -> None:
    if not np.allclose(Q, Q.T, atol=1e-12, rtol=1e-9):
        raise DesignError("q_not_psd", "Q must be symmetric", field)
    lo = float(np.linalg.eigvalsh(Q).min())
    if lo < -1e-10 * max(1.0, float(np.abs(Q).max())):
        raise DesignError("q_not_psd", f"Q must be positive semidefinite (smallest eigenvalue {lo:.3g})", field)


def check_r(R: Array, field: str = "R") -> None:
    if not np.allclose(R, R.T, atol=1e-12, rtol=1e-9):
        raise DesignError("r_not_pd", "R must be symmetric", field)
    lo = float(np.linalg.eigvalsh(R).min())
    if lo <= 0:
        raise DesignError("r_not_pd", f"R must be positive definite (smallest eigenvalue {lo:.3g})", field)


def uncontrollable_modes(A: Array, B: Array, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues of A with Re >= 0 that fail the PBH rank test on [A - sI, B]."""
    n = A.shape[0]
    bad = []
    for s in np.linalg.eigvals(A):
        if s.real >= -tol:
            M = np.hstack([A - s * np.eye(n), B])
            if np.linalg.matrix_rank(M, tol=1e-8 * max(1.0, np.abs(M).max())) < n:
                bad.append(complex(s))
    return bad


def check_stabilisable(A: Array, B: Array, field: str = "") -> None:
    bad = uncontrollable_modes(A, B)
    if bad:
        raise DesignError("not_stabilisable",
                          f"(A, B) is not stabilisable: modes {sorted({round(b.real, 6) for b in bad})} "
                          "cannot be moved by the inputs", field)


def observability_rank(A: Array, C: Array) -> int:
    import control            # here, not at the top: the loop process unpickles designs without it

    O = control.obsv(A, C)
    return int(np.linalg.matrix_rank(O, tol=1e-9 * max(1.0, np.abs(O).max())))


def check_observable(A: Array, C: Array, field: str = "", name: str = "") -> None:
    rank = observability_rank(A, C)
    if rank < A.shape[0]:
        what = f"output set {name!r}" if name else "(A, C)"
        raise DesignError("unobservable", f"{what} is not observable: the observability matrix has "
                          f"rank {rank} of {A.shape[0]}", field)


def check_stable(poles: ArrayLike, field: str, what: str = "closed loop") -> None:
    poles = np.asarray(poles)
    worst = float(np.max(poles.real))
    if worst >= 0:
        raise DesignError("unstable", f"{what} is not stable: a pole has real part {worst:.4g} >= 0", field)


def check_poles(poles: ArrayLike, n: int, rank: int, field: str) -> CArray:
    """Validate requested poles: count, finite, conjugate pairs, multiplicity, stability."""
    try:
        p = np.asarray(poles, dtype=complex).ravel()
    except (TypeError, ValueError):
        raise DesignError("shape", f"poles must be numbers, got {poles!r}", field) from None
    if p.shape != (n,):
        raise DesignError("shape", f"expected {n} poles, got {p.size}", field)
    check_finite(p, field)
    for z in p[np.abs(p.imag) > 1e-12]:
        if not np.any(np.isclose(p, np.conj(z), rtol=1e-9, atol=1e-12)):
            raise DesignError("pole_conjugate", f"complex pole {z:.4g} has no conjugate {np.conj(z):.4g}", field)
    counts = Counter(np.round(p, 9).tolist())
    for z, k in counts.items():
        if k > rank:
            raise DesignError("pole_multiplicity", f"pole {z:.4g} is repeated {k} times; "
                              f"at most {rank} (the rank of the input/output matrix) can be placed", field)
    check_stable(p, field, "requested pole set")
    return p


def place(A: Array, B: Array, poles: ArrayLike, field: str) -> Array:
    """K with eig(A - B K) = poles, rejecting every case scipy only warns about."""
    rank = int(np.linalg.matrix_rank(B))
    p = check_poles(poles, A.shape[0], rank, field)
    check_stabilisable(A, B, field)
    if uncontrollable_modes(A, B, tol=np.inf):
        raise DesignError("placement", "(A, B) is not controllable: every pole cannot be placed", field)
    from scipy.signal import place_poles

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            K = place_poles(A, B, p, maxiter=PLACE_MAXITER).gain_matrix
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise DesignError("placement", f"pole placement failed: {exc}", field) from None
    # scipy warns when its robustness iteration does not converge; the poles may still be
    # exact (accepted) or missed (rejected): eig(A - B K) decides.
    got = np.sort_complex(np.linalg.eigvals(A - B @ K))
    want = np.sort_complex(p)
    if not np.all(np.abs(got - want) <= PLACE_RTOL * np.abs(want) + 1e-12 * np.abs(want).max()):
        why = "did not converge" if caught else "missed the poles"
        raise DesignError("placement", f"pole placement {why}: asked {np.round(want, 6)}, "
                          f"got {np.round(got, 6)}", field)
    return K


def place_observer(A: Array, C: Array, poles: ArrayLike, field: str, name: str = "") -> Array:
    """Observer gain L (n, k) with eig(A - L C) = poles (by duality: place(A', C')')."""
    check_observable(A, C, field, name)
    return place(A.T, C.T, poles, field).T


def lqr(A: Array, B: Array, Q: ArrayLike, R: ArrayLike, field: str = "") -> tuple[Array, Array, CArray]:
    """Linear quadratic regulator for a continuous system, with every input checked.

    The gain minimises the cost of the lab's Part 3 (eq. 41)

    .. math:: J = \\int_0^\\infty (x^T Q x + u^T R u)\\, dt

    for :math:`\\dot x = A x + B u` under :math:`u = -K x`, with :math:`K = R^{-1} B^T S` and
    :math:`S` the stabilising solution of the algebraic Riccati equation

    .. math:: A^T S + S A - S B R^{-1} B^T S + Q = 0.

    python-control's ``lqr`` solves it; this function first enforces what that solver only
    assumes (finite numbers, shapes, Q symmetric PSD, R symmetric PD, (A, B) stabilisable) and
    afterwards that the closed loop is stable, each with its own :class:`DesignError` code.

    Parameters
    ----------
    A : (n, n) array_like
        System matrix.
    B : (n, m) array_like
        Input matrix.
    Q : (n,) or (n, n) array_like
        State weight: a diagonal or a full matrix.
    R : (m,) or (m, m) array_like
        Input weight: a diagonal or a full matrix.
    field : str
        The configuration entry the weights come from (``"lqr"``), named in errors.

    Returns
    -------
    K : (m, n) ndarray
        State-feedback gain.
    S : (n, n) ndarray
        Solution of the Riccati equation.
    poles : (n,) ndarray
        Closed-loop eigenvalues :math:`\\mathrm{eig}(A - B K)`.

    Examples
    --------
    The report's Part 3 P2 design on x = [p, pdot, edot]:

    >>> from plant.params import HeliParams
    >>> from plant.model import part3_model
    >>> A, B, C = part3_model(HeliParams())
    >>> K, S, poles = lqr(A, B, [20, 10, 50], [0.1, 1])
    >>> round(float(K[0, 2]), 2), round(float(K[1, 0]), 2)
    (22.36, 4.47)
    """
    Qm, Rm = _lqr_weights(B, Q, R, field)
    check_stabilisable(A, B, field)
    K, S = _riccati_gain(A, B, Qm, Rm, field)
    poles = np.linalg.eigvals(A - B @ K)
    check_stable(poles, field)
    return K, S, poles


def _lqr_weights(B: Array, Q: ArrayLike, R: ArrayLike, field: str = "") -> tuple[Array, Array]:
    """The weights of :func:`lqr` as checked matrices: Q (n, n) symmetric PSD, R (m, m) symmetric PD,
    for B (n, m); a diagonal given as a vector becomes its matrix. Errors name ``field``.q and .r."""
    n, m = B.shape
    q, r = (f"{field}.q", f"{field}.r") if field else ("Q", "R")
    Qm, Rm = as_matrix(Q, n, q), as_matrix(R, m, r)
    check_q(Qm, q)
    check_r(Rm, r)
    return Qm, Rm


def _riccati_gain(A: Array, B: Array, Q: Array, R: Array, field: str) -> tuple[Array, Array]:
    """K and S of :func:`lqr` from python-control's solver, whose failures become one :class:`DesignError`."""
    import control

    try:
        K, S, _ = control.lqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several types for a bad Riccati problem
        raise DesignError("unstable", f"LQR has no stabilising solution ({exc}); "
                          "is every unstable mode weighted in Q?", field) from None
    return np.asarray(K, dtype=float), np.asarray(S, dtype=float)


def reference_gain(A: Array, B: Array, K: Array, C: Array, field: str = "") -> Array:
    """Reference feed-forward gain for unit DC gain from r to the tracked outputs, eq. (43) and (61).

    With :math:`u = P r - K x` the closed loop :math:`\\dot x = (A - B K) x + B P r` settles at
    :math:`x_\\infty = (B K - A)^{-1} B P r`; asking :math:`C x_\\infty = r` gives

    .. math:: P = \\left[ C (B K - A)^{-1} B \\right]^{-1}.

    Parameters
    ----------
    A : (n, n) ndarray
    B : (n, m) ndarray
    K : (m, n) ndarray
        The state-feedback gain (for LQR + I, its columns on the plant's states only).
    C : (m, n) ndarray
        The tracked outputs, as many as inputs (Part 3: p and edot).
    field : str
        The configuration entry named in errors.

    Returns
    -------
    P : (m, m) ndarray
        Raises :class:`DesignError` ``singular_reference`` when no such gain exists.

    Examples
    --------
    >>> from plant.params import HeliParams
    >>> from plant.model import part3_model
    >>> A, B, C = part3_model(HeliParams())
    >>> K, _, _ = lqr(A, B, [20, 10, 50], [0.1, 1])
    >>> P = reference_gain(A, B, K, C)
    >>> bool(np.allclose(C @ np.linalg.solve(B @ K - A, B) @ P, np.eye(2)))
    True
    """
    try:
        M = C @ np.linalg.solve(B @ K - A, B)
    except np.linalg.LinAlgError:
        raise DesignError("singular_reference", "B K - A is singular: the closed loop has a pole "
                          "at 0, no reference gain", field) from None
    if abs(np.linalg.det(M)) < 1e-12 * max(1.0, float(np.abs(M).max())) ** M.shape[0]:
        raise DesignError("singular_reference", "C (BK - A)^-1 B is singular: no reference gain", field)
    return np.linalg.inv(M)


def appendix_c_poles(r0: complex, n: int, scale: float = 20.0, spacing: float = 0.15,
                     slow: ArrayLike = (), field: str = "observer") -> Array:
    """Observer poles by the report's Appendix C rule.

    ``poles = scale * (-|r0|) * (1, 1 + spacing, ..., 1 + (n-1) spacing)``, then the first
    ``len(slow)`` poles multiplied by ``slow`` (the report slows them for y = (e, lam)).
    The report multiplies r0 itself; its closed loop is real, and -|r0| keeps the poles on the
    negative real axis when a design has complex poles.
    """
    for name, v in (("scale", scale), ("spacing", spacing)):
        if not np.isfinite(v) or v <= 0:
            raise DesignError("non_finite" if not np.isfinite(v) else "shape",
                              f"{name} must be a positive number, got {v}", f"{field}.{name}")
    slow = np.asarray(slow, dtype=float).ravel()
    check_finite(slow, f"{field}.slow")
    if slow.size > n or np.any(slow <= 0):
        raise DesignError("shape", f"slow must hold at most {n} positive factors", f"{field}.slow")
    poles = -abs(r0) * scale * (1.0 + spacing * np.arange(n))
    poles[: slow.size] *= slow
    return poles
