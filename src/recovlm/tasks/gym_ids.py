"""The Gymnasium ids of the motion tasks, registered when ``recovlm`` is imported.

``import recovlm`` then ``gymnasium.make("recovlm/TargetReach-v0")`` works, as it does for
gymnasium-robotics. The import stays cheap: this table holds each id's task and step limit
(a test checks it against the task classes), the entry point is a string, so MuJoCo and the
task modules load only when an env is made, and Gymnasium itself is not imported by
``import recovlm``: the ids are registered the moment Gymnasium is (at once if it already is).
A task added outside this table registers when :mod:`recovlm.tasks.gym_env` is imported.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys
import warnings

#: gym id -> (task id, max_episode_steps: the task's ``protocol.max_steps``)
GYM_TASKS: dict[str, tuple[str, int]] = {
    "recovlm/TargetReach-v0": ("target-reach", 20),
    "recovlm/TargetReachWide-v0": ("target-reach-wide", 20),
    "recovlm/Rotation-v0": ("rotation", 10),
    "recovlm/RotationWrist-v0": ("rotation-wrist", 10),
    "recovlm/Grasp1D-v0": ("grasp-1d", 15),
    "recovlm/Grasp2D-v0": ("grasp-2d", 15),
    "recovlm/Grasp3D-v0": ("grasp-3d", 15),
    "recovlm/Grasp1DTape-v0": ("grasp-1d-tape", 15),
    "recovlm/Grasp2DTape-v0": ("grasp-2d-tape", 15),
    "recovlm/Grasp3DTape-v0": ("grasp-3d-tape", 15),
    "recovlm/LegoAssembly-v0": ("lego-assembly", 20),
}
ENTRY_POINT = "recovlm.tasks.gym_env:MotionEnv"


def register_gym_ids() -> list[str]:
    """Register every id of :data:`GYM_TASKS` with Gymnasium (once); returns the ids."""
    import gymnasium

    for gym_id, (task_id, max_steps) in GYM_TASKS.items():
        if gym_id not in gymnasium.registry:
            gymnasium.register(id=gym_id, entry_point=ENTRY_POINT, kwargs={"task_id": task_id},
                               max_episode_steps=max_steps)
    return list(GYM_TASKS)


class _RegisterWhenGymnasiumLoads(importlib.abc.MetaPathFinder):
    """Finds nothing itself: when ``gymnasium`` is first imported it lets the usual finders
    find it and registers the ids right after the package has run."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        _remove_hook()
        spec = importlib.util.find_spec(name)  # the finders after this one
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            try:
                register_gym_ids()
            except Exception as err:  # never break the user's `import gymnasium`
                warnings.warn(f"recovlm could not register its Gymnasium ids: {err}",
                              stacklevel=2)

        loader.exec_module = exec_then_register  # this spec's own loader instance
        return spec


_HOOK = _RegisterWhenGymnasiumLoads()


def _remove_hook() -> None:
    if _HOOK in sys.meta_path:
        sys.meta_path.remove(_HOOK)


def register_on_gymnasium_import() -> None:
    """Register the ids now if Gymnasium is imported, else as soon as it is."""
    if "gymnasium" in sys.modules:
        register_gym_ids()
    elif _HOOK not in sys.meta_path:
        sys.meta_path.insert(0, _HOOK)
