"""The simulated world: a MuJoCo Kinova Gen3 arm with a Robotiq 2F-85 gripper on a table."""

from recovlm.sim.gl import configure_gl

configure_gl()

from recovlm.sim.world import CameraSpec, World  # noqa: E402

__all__ = ["CameraSpec", "World", "configure_gl"]
