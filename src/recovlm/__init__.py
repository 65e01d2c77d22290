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

#: the names a user of the library needs, imported on first use (``import recovlm`` stays
#: cheap: no MuJoCo, no SDK until one of them is touched)
_EXPORTS = {
    "make_task": "recovlm.tasks.registry",  # a simulated motion task by id
    "task_ids": "recovlm.tasks.registry",
    "make_policy": "recovlm.policies.factory",  # reference | vlm | openvla
    "make_client": "recovlm.vlm.factory",  # a VLM client from a spec, e.g. "openai:gpt-4o"
    "get_strategy": "recovlm.prompting.strategy",  # a prompt strategy by name or file
    "PRESETS": "recovlm.prompting.strategy",
    "Strategy": "recovlm.prompting.strategy",
    "run_episode": "recovlm.eval.runner",  # one episode, its record returned
    "run_episodes": "recovlm.eval.motion_kind",  # a run folder, resumable
    "episode_seeds": "recovlm.seeding",
    "load_run": "recovlm.api",  # a run folder read back, typed
    "RunResult": "recovlm.api",
    "Corrector": "recovlm.corrector",  # the method in your own robot loop
    "TaskSpec": "recovlm.spec",
    "load_spec": "recovlm.spec",
    "spec_of": "recovlm.spec",
    "make_recoverer": "recovlm.tasklevel.recoverers",  # a task-level recoverer
    "run_suite": "recovlm.tasklevel.kind",  # a task-level suite, graded D / A / P
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'recovlm' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
