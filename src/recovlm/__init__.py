"""recovlm: robot failure detection and recovery with vision-language models.

The offscreen OpenGL backend must be chosen before MuJoCo is imported anywhere, so the package
does it first (see :mod:`recovlm.sim.gl`). It also registers the Gymnasium ids of the motion
tasks, lazily (see :mod:`recovlm.tasks.gym_ids`): ``import recovlm`` then
``gymnasium.make("recovlm/TargetReach-v0")`` works, and neither Gymnasium nor MuJoCo is
imported until it is used.
"""

from recovlm.sim.gl import configure_gl as _configure_gl

_configure_gl()

from recovlm.tasks.gym_ids import register_on_gymnasium_import as _register_gym_ids  # noqa: E402

_register_gym_ids()

__version__ = "0.1.0"
