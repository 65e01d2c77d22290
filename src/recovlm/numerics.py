"""Arithmetic whose result does not depend on the CPU it runs on.

NumPy hands ``a @ b``, ``np.dot``, ``np.linalg.norm`` and ``np.linalg.solve`` to the BLAS it
was built with, and OpenBLAS picks its kernels by CPU (``OPENBLAS_CORETYPE`` overrides the
pick): a Haswell, a SkylakeX and a Sandybridge kernel sum a product in different orders and
round differently in the last bits. NumPy also dispatches ``np.arctan2``, ``np.tan``,
``np.arccos``, ``np.exp`` and ``np.log`` to AVX-512 (SVML) code on a CPU that has it, and to
the C library elsewhere. Contact amplifies a last-bit difference into another grasp, so an
episode rerun from a published seed on another machine would be another episode.

Everything on the episode path (the arm's solve, the weld of a held object, camera
projections, the tasks' metrics, the controllers' and answerers' decisions) computes through
this module instead, or through MuJoCo's own routines, which are compiled once for every
x86-64 CPU:

- products and sums in a fixed order of elementwise operations (each IEEE-exact, whatever
  SIMD width runs it) or correctly rounded (:func:`math.fsum`);
- transcendental functions from :mod:`math`, that is the C library MuJoCo's own physics uses.

``tests/test_numerics.py`` keeps the rest of the code from calling the CPU-dependent routines
again (an AST scan of ``src/recovlm``), and ``tests/eval/test_same_episodes_anywhere.py`` runs
the pin episodes under three OpenBLAS kernels and with NumPy's AVX-512 dispatch switched off
and compares them field for field. What the results still depend on (MuJoCo, Mesa, the C
library's FMA code paths) is recorded in each run's ``run.json`` (:mod:`recovlm.eval.provenance`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["acos", "atan2", "dot", "matmul", "norm", "solve", "tan", "wrap_angle"]

# Scalars: the C library's functions, as MuJoCo's physics uses them (NumPy's own dispatch
# differs by CPU).
atan2 = math.atan2
acos = math.acos
tan = math.tan

ArrayLike = np.ndarray | Sequence[float]


def dot(a: ArrayLike, b: ArrayLike) -> float:
    """The inner product of two vectors, correctly rounded (so the same on every CPU)."""
    return math.fsum((np.asarray(a, float) * np.asarray(b, float)).ravel().tolist())


def norm(v: ArrayLike) -> float:
    """The Euclidean length of a vector (or of a flattened array)."""
    x = np.asarray(v, float).ravel()
    return math.sqrt(math.fsum((x * x).tolist()))


def matmul(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """``a @ b`` for matrices and vectors (1-D or 2-D operands, as ``@`` takes them), summed
    in the fixed order k = 0, 1, ... of the shared index, one elementwise multiply and add at
    a time: every element is the same sum in the same order on every CPU."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    if a.ndim not in (1, 2) or b.ndim not in (1, 2):
        raise ValueError(f"matmul takes 1-D or 2-D operands, got {a.ndim}-D and {b.ndim}-D")
    a2 = a[None, :] if a.ndim == 1 else a
    b2 = b[:, None] if b.ndim == 1 else b
    if a2.shape[1] != b2.shape[0]:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not line up")
    out = a2[:, 0:1] * b2[0:1, :]
    for k in range(1, a2.shape[1]):
        out = out + a2[:, k:k + 1] * b2[k:k + 1, :]
    if a.ndim == 1:
        out = out[0]
    if b.ndim == 1:
        out = out[..., 0]
    return out


def solve(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """``x`` with ``a @ x = b`` for a small square ``a``: Gaussian elimination with partial
    pivoting, row by row in a fixed order. Raises :class:`numpy.linalg.LinAlgError` for a
    singular matrix, as ``np.linalg.solve`` does."""
    m = np.array(a, float)
    x = np.array(b, float)
    n = m.shape[0]
    if m.shape != (n, n) or x.shape[0] != n:
        raise ValueError(f"solve: a must be square and match b, got {m.shape} and {x.shape}")
    for col in range(n):
        pivot = col + int(np.argmax(np.abs(m[col:, col])))
        if m[pivot, col] == 0.0:
            raise np.linalg.LinAlgError("Singular matrix")
        if pivot != col:
            m[[col, pivot]] = m[[pivot, col]]
            x[[col, pivot]] = x[[pivot, col]]
        for row in range(col + 1, n):
            f = m[row, col] / m[col, col]
            m[row, col:] = m[row, col:] - f * m[col, col:]
            x[row] = x[row] - f * x[col]
    for col in range(n - 1, -1, -1):
        x[col] = (x[col] - (matmul(m[col, col + 1:], x[col + 1:]) if col + 1 < n else 0.0)) \
            / m[col, col]
    return x


def wrap_angle(angle: float) -> float:
    """An angle in radians wrapped to [-pi, pi] (an exact IEEE remainder, no complex exp)."""
    return math.remainder(float(angle), 2.0 * math.pi)
