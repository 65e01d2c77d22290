"""recovlm: robot failure detection and recovery with vision-language models.

The offscreen OpenGL backend must be chosen before MuJoCo is imported anywhere, so the package
does it first (see :mod:`recovlm.sim.gl`).
"""

from recovlm.sim.gl import configure_gl as _configure_gl

_configure_gl()

__version__ = "0.1.0"
