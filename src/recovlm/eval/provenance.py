"""What a run's episodes depend on besides its seed and options: the machine's software.

Every run folder's ``run.json`` records it beside the run's identity (:mod:`recovlm.eval.outdir`):

- ``recovlm``, ``mujoco``, ``numpy``, ``opencv``: versions (and recovlm's git commit when it
  runs from a checkout);
- ``machine``, ``libc`` and the CPU (model, and the flags code paths are chosen by: ``fma``,
  ``avx2``, ``avx512f``);
- ``blas``: the BLAS NumPy loaded, its version and the kernel it chose (``coretype``, which
  ``OPENBLAS_CORETYPE`` overrides); ``numpy.cpu_features``: the SIMD NumPy dispatches to;
- ``gl``: the rendering backend (``MUJOCO_GL``) and the GL vendor, renderer and version
  strings (Mesa's version is in the last one).

Some of these change episodes and some are recorded only (:data:`EPISODE_FIELDS`). The BLAS
kernel and NumPy's dispatch do not: everything on the episode path computes through
:mod:`recovlm.numerics` or MuJoCo, and ``tests/eval/test_same_episodes_anywhere.py`` shows the
pin episodes equal under three OpenBLAS kernels and without AVX-512. The C library's math
does: glibc picks FMA code paths for ``sin``, ``atan2``... on a CPU with FMA, and MuJoCo's
physics calls them (measured: grasp-1d's in-hand tilt moves in its fourth digit when glibc is
told the CPU has no FMA). So do the renderer (llvmpipe's vector width follows the CPU),
MuJoCo, NumPy's random streams and OpenCV between versions, and recovlm itself.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

#: the fields (dotted paths) whose change can change episodes: a resume refuses to mix them
EPISODE_FIELDS = ("recovlm.version", "mujoco", "numpy.version", "opencv", "machine", "libc",
                  "cpu.fma", "gl.backend", "gl.vendor", "gl.renderer", "gl.version")

_CPU_FLAGS = ("fma", "avx", "avx2", "avx512f")


def collect() -> dict[str, Any]:
    """This process's provenance (read once per process; a copy each call)."""
    return json.loads(json.dumps(_collect()))


@functools.lru_cache(maxsize=1)
def _collect() -> dict[str, Any]:
    import mujoco
    import numpy

    return {
        "recovlm": _recovlm(),
        "mujoco": mujoco.__version__,
        "numpy": {"version": numpy.__version__, "cpu_features": " ".join(_numpy_features())},
        "opencv": _opencv(),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "libc": " ".join(platform.libc_ver()).strip() or "unknown",
        "cpu": _cpu(),
        "blas": _blas(),
        "gl": dict(_gl()),
    }


def episode_changes(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """``field: 'old' there, 'new' here`` for each of :data:`EPISODE_FIELDS` that differs."""
    out = []
    for field in EPISODE_FIELDS:
        a, b = _get(old, field), _get(new, field)
        if a != b:
            out.append(f"{field}: {a!r} there, {b!r} here")
    return out


def _get(tree: dict[str, Any], dotted: str) -> Any:
    value: Any = tree
    for key in dotted.split("."):
        value = value.get(key) if isinstance(value, dict) else None
    return value


def _recovlm() -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    try:
        info: dict[str, Any] = {"version": version("recovlm")}
    except PackageNotFoundError:
        info = {"version": "unknown"}
    commit = _git_commit(Path(__file__).resolve().parents[3])
    if commit:
        info["commit"] = commit
    return info


@functools.lru_cache(maxsize=1)
def _git_commit(root: Path) -> str | None:
    if not (root / ".git").exists():
        return None
    try:
        proc = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "src"],
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return None
    return proc.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def _numpy_features() -> list[str]:
    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # NumPy 1.x
        from numpy.core._multiarray_umath import __cpu_features__  # type: ignore[no-redef]
    return sorted(k for k, on in __cpu_features__.items() if on)


def _opencv() -> str | None:
    try:
        import cv2
    except ImportError:
        return None
    return cv2.__version__


@functools.lru_cache(maxsize=1)
def _cpu() -> dict[str, Any]:
    model, flags = platform.processor() or "unknown", set()
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name") and model in ("unknown", "", platform.machine()):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return {"model": model, **{f: f in flags for f in _CPU_FLAGS}}


def _blas() -> dict[str, Any]:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return {"name": "unknown"}
    for lib in threadpool_info():
        if lib.get("user_api") == "blas":
            return {"name": lib.get("internal_api"), "version": lib.get("version"),
                    "coretype": lib.get("architecture"),
                    "coretype_forced": os.environ.get("OPENBLAS_CORETYPE")}
    return {"name": "none loaded"}


@functools.lru_cache(maxsize=1)
def _gl() -> tuple[tuple[str, Any], ...]:
    """The GL backend and what the driver says it is, from a 1x1 context of its own."""
    from recovlm.sim.gl import gl_problem

    backend = os.environ.get("MUJOCO_GL", "")
    if gl_problem():
        return (("backend", backend), ("problem", gl_problem()))
    try:
        import mujoco
        from OpenGL import GL

        ctx = mujoco.GLContext(1, 1)
        try:
            ctx.make_current()
            strings = {name: GL.glGetString(enum).decode("utf-8", "replace")
                       for name, enum in (("vendor", GL.GL_VENDOR), ("renderer", GL.GL_RENDERER),
                                          ("version", GL.GL_VERSION))}
        finally:
            ctx.free()
    except Exception as err:  # noqa: BLE001 - provenance never stops a run
        return (("backend", backend), ("problem", f"{type(err).__name__}: {err}"))
    return (("backend", backend), *strings.items())
