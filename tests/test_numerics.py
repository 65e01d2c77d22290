"""recovlm.numerics: arithmetic that is the same on every CPU, and the rule that the package
computes through it (never through NumPy's BLAS or its CPU-dispatched transcendental
functions)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from recovlm import numerics

SRC = Path(__file__).resolve().parents[1] / "src" / "recovlm"

#: NumPy functions whose result depends on the CPU: the BLAS routes, and the ufuncs NumPy
#: dispatches to AVX-512 (SVML) code on a CPU that has it (measured: tan, arctan2, arccos,
#: exp and log differ in the last bits between an AVX-512 and an AVX2 dispatch)
CPU_DEPENDENT = frozenset({
    "dot", "vdot", "inner", "matmul", "einsum", "tensordot", "kron",
    "tan", "arctan2", "arctan", "arcsin", "arccos", "arcsinh", "arccosh", "arctanh",
    "sinh", "cosh", "tanh", "exp", "exp2", "expm1", "log", "log2", "log10", "log1p",
    "power", "float_power", "cbrt", "angle",
})


def cpu_dependent_calls(source: str) -> list[tuple[int, str]]:
    """(line, what) for each ``@``, ``.dot(...)``, ``np.linalg.*`` or CPU-dependent NumPy
    function in a module's source."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.MatMult):
            found.append((node.lineno, "@"))
        elif isinstance(node, ast.Attribute):
            base = node.value
            if isinstance(base, ast.Name) and base.id in ("np", "numpy"):
                if node.attr in CPU_DEPENDENT or node.attr == "linalg":
                    found.append((node.lineno, f"np.{node.attr}"))
            elif node.attr == "dot" and not (isinstance(base, ast.Name) and base.id == "numerics"):
                found.append((node.lineno, ".dot"))
    return found


def test_the_package_computes_nothing_through_cpu_dependent_routines():
    offenders = [f"{path.relative_to(SRC)}:{line}: {what}"
                 for path in sorted(SRC.rglob("*.py")) if path.name != "numerics.py"
                 for line, what in cpu_dependent_calls(path.read_text(encoding="utf-8"))]
    assert not offenders, ("these give other numbers on another CPU; use recovlm.numerics "
                           "(or MuJoCo's mju_* routines):\n" + "\n".join(offenders))


def test_the_scan_finds_each_kind_of_cpu_dependent_call():
    src = ("import numpy as np\nc = a @ b\nc @= b\nd = a.dot(b)\nn = np.linalg.norm(a)\n"
           "t = np.arctan2(y, x)\ns = np.sin(x)\nq = numerics.matmul(a, b)\n")
    src += "r = numerics.dot(a, b)\n"
    assert sorted(cpu_dependent_calls(src)) == [(2, "@"), (3, "@"), (4, ".dot"), (5, "np.linalg"),
                                                (6, "np.arctan2")]


@pytest.mark.parametrize("shape_a,shape_b", [((3, 3), (3, 3)), ((6, 7), (7, 6)), ((3, 3), (3,)),
                                             ((3,), (3, 3)), ((4,), (4,)), ((2, 5), (5, 1))])
def test_matmul_agrees_with_numpy_to_rounding(shape_a, shape_b):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=shape_a), rng.normal(size=shape_b)
    got = numerics.matmul(a, b)
    want = np.matmul(a, b)
    assert np.shape(got) == np.shape(want)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_matmul_sums_in_index_order():
    # 1e16 + 1 - 1e16 is 0 in index order, 1 in any order that adds the 1 last
    assert numerics.matmul([1e16, 1.0, -1e16], [1.0, 1.0, 1.0]) == 0.0
    with pytest.raises(ValueError, match="do not line up"):
        numerics.matmul(np.ones((2, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="1-D or 2-D"):
        numerics.matmul(np.ones((2, 2, 2)), np.ones(2))


def test_dot_and_norm_are_correctly_rounded():
    assert numerics.dot([1e16, 1.0, -1e16], [1.0, 1.0, 1.0]) == 1.0  # fsum: exact
    assert numerics.norm([3.0, 4.0]) == 5.0
    assert numerics.norm(np.zeros(3)) == 0.0
    v = np.random.default_rng(1).normal(size=7)
    assert math.isclose(numerics.norm(v), float(np.sqrt(np.sum(v * v))), rel_tol=1e-15)


def test_solve_solves_and_refuses_a_singular_matrix():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    b = rng.normal(size=3)
    x = numerics.solve(a, b)
    np.testing.assert_allclose(np.matmul(a, x), b, atol=1e-12)
    # a zero leading pivot needs the row swap
    np.testing.assert_allclose(numerics.solve([[0.0, 1.0], [2.0, 0.0]], [3.0, 4.0]), [2.0, 3.0])
    with pytest.raises(np.linalg.LinAlgError):
        numerics.solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 1.0])
    with pytest.raises(ValueError, match="square"):
        numerics.solve(np.ones((2, 3)), np.ones(2))


def test_wrap_angle_and_the_scalar_functions():
    assert numerics.wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert numerics.wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert numerics.wrap_angle(0.25) == 0.25
    assert numerics.atan2(1.0, 1.0) == math.atan2(1.0, 1.0)
