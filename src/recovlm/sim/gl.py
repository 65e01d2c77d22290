"""Pick an offscreen OpenGL backend for MuJoCo before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` once, at import time, and an unset value fails on a headless machine.
When the user has not chosen, we probe EGL and then OSMesa, each in a short subprocess (a backend
cannot be swapped inside a process once PyOpenGL has loaded), keep the first that renders,
and remember it in the user cache so later processes skip the probe.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\n"
    "r = mujoco.Renderer(m, 8, 8)\n"
    "d = mujoco.MjData(m)\n"
    "r.update_scene(d)\n"
    "r.render()\n"
)
CANDIDATES = ("egl", "osmesa")


class RenderingUnavailableError(RuntimeError):
    """No offscreen OpenGL backend works on this machine."""


def _works(backend: str) -> tuple[bool, str]:
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                              text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return False, "timed out"
    lines = proc.stderr.strip().splitlines()
    return proc.returncode == 0, (lines[-1] if lines else "")


def _cache_file() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "recovlm" / "gl-backend"


#: glfw needs a display; the two others render headless. MuJoCo rejects anything else at import.
VALID = ("egl", "osmesa", "glfw")
_problem: str | None = None


def gl_problem() -> str | None:
    """Why rendering cannot work in this process (None when a backend was found)."""
    return _problem


def configure_gl() -> str:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) to a working backend and return its name.

    Never raises: a machine without OpenGL can still list tasks, fetch assets or run the
    task-level cases; the reason is kept and raised as :class:`RenderingUnavailableError`
    by the first render.
    """
    global _problem
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        if chosen not in VALID:
            _problem = (f"MUJOCO_GL={chosen!r} is not a MuJoCo rendering backend; use egl or "
                        "osmesa (headless) or glfw (with a display), or unset it")
            del os.environ["MUJOCO_GL"]  # so that MuJoCo itself still imports
            return ""
        os.environ.setdefault("PYOPENGL_PLATFORM", chosen if chosen in CANDIDATES else "")
        return chosen
    if "mujoco" in sys.modules:  # too late to choose: keep whatever MuJoCo picked
        return ""
    cached = _cache_file()
    if cached.exists() and cached.read_text().strip() in CANDIDATES:
        backend = cached.read_text().strip()
        os.environ["MUJOCO_GL"] = backend
        os.environ["PYOPENGL_PLATFORM"] = backend
        return backend
    errors = []
    for backend in CANDIDATES:
        ok, err = _works(backend)
        if ok:
            os.environ["MUJOCO_GL"] = backend
            os.environ["PYOPENGL_PLATFORM"] = backend
            try:
                cached.parent.mkdir(parents=True, exist_ok=True)
                tmp = cached.with_name(f"{cached.name}.{os.getpid()}.tmp")
                tmp.write_text(backend + "\n")
                tmp.replace(cached)  # atomic: processes starting together never read half
            except OSError:
                pass  # a read-only home only costs a probe per process
            return backend
        errors.append(f"{backend}: {err}")
    _problem = ("No offscreen OpenGL backend works (" + "; ".join(errors) + "). Install Mesa's "
                "EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) or OSMesa (apt-get "
                "install libosmesa6), or set MUJOCO_GL yourself.")
    return ""


def release_current() -> None:
    """Leave this thread with no OpenGL context current, so that another thread of this
    process may make current a context this one used (EGL and GLFW refuse a context that is
    current in another thread; OSMesa rebinds in any thread). Threads that share a scene take
    turns: each renders under the process's GL lock and releases before letting go."""
    backend = os.environ.get("MUJOCO_GL")
    if backend == "egl":
        import mujoco.egl as egl

        if egl.EGL_DISPLAY is not None:
            egl.EGL.eglMakeCurrent(egl.EGL_DISPLAY, egl.EGL.EGL_NO_SURFACE,
                                   egl.EGL.EGL_NO_SURFACE, egl.EGL.EGL_NO_CONTEXT)
    elif backend == "glfw":
        import glfw

        glfw.make_context_current(None)
