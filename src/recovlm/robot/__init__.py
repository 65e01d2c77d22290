"""The method on a robot: the :class:`Robot` protocol, the simulated robot, the HTTP robot
server and its client, and the Kinova Gen3 driver (extra ``[kinova]``).

    Robot (protocol)  <- SimRobot (MuJoCo task) | KinovaRobot (Kortex API + RealSense)
      ^ served by RobotServer (``recovlm robot-server``)
      ^ driven over HTTP by RobotClient, wrapped as RobotEpisode for the episode loop
"""

from recovlm.robot.base import (Applied, EpisodeInfo, Move, Pose, Robot, RobotConnectionError,
                                RobotError, RobotInfo, StepResult)

__all__ = ["Applied", "EpisodeInfo", "Move", "Pose", "Robot", "RobotConnectionError",
           "RobotError", "RobotInfo", "StepResult"]
