"""The command-line side of :mod:`recovlm.robot`: ``recovlm robot-server`` and
``recovlm run TASK --robot URL`` (whose episodes run through the one motion path,
:func:`recovlm.cli.run.run_motion_episodes`). Thin over the library, like every command: parse,
build, one clear line for errors a user can fix."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, NoReturn, Optional

from recovlm.robot.base import RobotError


def parse_box(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``xmin,ymin,zmin,xmax,ymax,zmax`` (metres) -> a box; a clear error otherwise."""
    try:
        v = [float(x) for x in text.split(",")]
        if not all(math.isfinite(x) for x in v):
            raise ValueError
    except ValueError:
        raise ValueError(f"--workspace {text!r}: six finite numbers, xmin,ymin,zmin,xmax,ymax,"
                         "zmax (metres)") from None
    if len(v) != 6:
        raise ValueError(f"--workspace {text!r}: six numbers, xmin,ymin,zmin,xmax,ymax,zmax, "
                         f"got {len(v)}")
    lo, hi = tuple(v[:3]), tuple(v[3:])
    if any(a >= b for a, b in zip(lo, hi)):
        raise ValueError(f"--workspace {text!r}: every min must be below its max")
    return lo, hi  # type: ignore[return-value]


def build_robot(sim: Optional[str], kinova: Optional[Path], elements: Optional[str],
                max_translation_m: float, max_yaw_deg: float) -> Any:
    if (sim is None) == (kinova is None):
        raise ValueError("robot-server serves one robot: pass --sim TASK (the simulator) or "
                         "--kinova CONFIG.yaml (a Kinova Gen3)")
    if sim is not None:
        from recovlm.robot.sim import SimRobot
        from recovlm.tasks.registry import make_task

        if elements is not None:
            raise ValueError("--elements is for a real robot; the simulator switches its key "
                             "visual elements per episode")
        return SimRobot(make_task(sim), max_translation_m, max_yaw_deg)
    from recovlm.robot.kinova import KinovaConfig, KinovaRobot

    config = KinovaConfig.from_yaml(kinova)
    if elements is not None:
        config = config.model_copy(update={
            "visual_elements": [e for e in elements.split(",") if e]})
    return KinovaRobot(config)


def serve(sim: Optional[str], kinova: Optional[Path], host: str, port: int,
          workspace: Optional[str], max_translation_m: float, max_yaw_deg: float,
          image_format: Optional[str], elements: Optional[str], echo: Callable[[str], None],
          fail: Callable[[str], NoReturn]) -> None:
    from recovlm.robot.server import Limits, RobotServer
    from recovlm.tasks.registry import UnknownTaskError

    try:
        box = parse_box(workspace) if workspace else None
        if not all(math.isfinite(v) and v > 0 for v in (max_translation_m, max_yaw_deg)):
            raise ValueError(f"--max-translation-m {max_translation_m} and --max-yaw-deg "
                             f"{max_yaw_deg}: each must be a finite positive number")
        if image_format not in (None, "jpeg", "png"):
            raise ValueError(f"--image-format must be jpeg or png, not {image_format!r}")
        robot = build_robot(sim, kinova, elements, max_translation_m, max_yaw_deg)
    except (ValueError, UnknownTaskError, RobotError) as err:
        fail(str(err))
    info = robot.info()
    # lossless by default for the simulator, so a run through the server sees the pixels an
    # in-process run sees; JPEG for cameras, where bandwidth matters and pixels are noisy anyway
    fmt = image_format or ("png" if info.simulated else "jpeg")
    limits = Limits(workspace=box or info.workspace, max_translation_m=max_translation_m,
                    max_yaw_deg=max_yaw_deg)
    try:
        server = RobotServer(robot, host, port, limits, image_format=fmt)
    except (RobotError, OSError) as err:
        robot.close()
        fail(f"cannot serve on {host}:{port}: {err}")
    echo(f"robot-server: {info.name} on {server.url} (cameras {', '.join(info.cameras)}; "
         f"workspace {limits.workspace}; largest move {max_translation_m} m, turn "
         f"{max_yaw_deg} deg; images {fmt}); POST {server.url}/stop halts it")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        robot.close()


def resolve_spec(task: str):
    """A task id (its spec, with no simulator built) or a YAML spec file."""
    from recovlm.spec import is_spec_path, load_spec, spec_of
    from recovlm.tasks.registry import get_task_class

    if is_spec_path(task):
        return load_spec(task)
    return spec_of(get_task_class(task))


def open_robot_run(task: str, robot_url: str, policy: str, model: Any, options: dict,
                   seed: int, confirm: bool, fail: Callable[..., NoReturn]) -> Any:
    """The policy and the robot episode source of ``recovlm run TASK --robot URL``, as a
    :class:`recovlm.eval.runner.MotionRun` for the one path that runs motion episodes; ``confirm``
    waits for Enter before each episode. A bad spec, option or robot is one line."""
    from recovlm.eval.runner import MotionRun, run_identity
    from recovlm.policies.factory import UnknownPolicyError, make_policy
    from recovlm.robot.client import RobotClient, RobotEpisode
    from recovlm.spec import SpecError
    from recovlm.tasks.registry import UnknownTaskError
    from recovlm.vlm.base import VLMError

    env = None
    try:
        spec = resolve_spec(task)
        pol = make_policy(policy, model=model, task=spec, **options)
        env = RobotEpisode(spec, RobotClient(robot_url),
                           key_visual_elements=getattr(pol, "visual_elements", True))
    except (SpecError, UnknownTaskError, UnknownPolicyError, ValueError, VLMError,
            RobotError) as err:
        if env is not None:
            env.close()
        fail(str(err))
    meta = {"task": spec.id, "policy": policy,
            "strategy": getattr(pol, "strategy", options.get("strategy")), "model": model.spec,
            **model.endpoint_meta()}
    unnorm_key = options.get("unnorm_key") if policy == "openvla" else None
    # a run on a robot is its own run: not resumed into an in-process folder, nor the reverse
    identity = run_identity(meta, seed, {"robot": True, "image_max_side": model.image_max_side,
                                         "unnorm_key": unnorm_key},
                            strategy=getattr(pol, "spec", None))
    prompt = "set the scene for the episode with seed {seed}, then press Enter " if confirm else None
    return MotionRun(env, pol, meta, identity, f"{spec.id} [{policy}] on {env.robot.name}",
                     outage_code=1, operator_prompt=prompt)
