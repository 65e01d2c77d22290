"""The simulated world: a MuJoCo Kinova Gen3 arm with a Robotiq 2F-85 gripper on a table."""
