"""Time one target-reach env step, split (inside real steps) into the Cartesian move (IK, ramp
and physics settle) and the render, against a bare ``mujoco.Renderer.render()`` of the same scene; and the peak memory of
an episode. Aim: a step costs at most 1.3 x (settle + bare render).

    .venv/bin/python benchmarks/bench_step.py [--repeats 30]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import time

import recovlm  # noqa: F401  (GL backend)
import mujoco

from recovlm.eval.runner import run_episode
from recovlm.policies.reference import ReferencePolicy
from recovlm.tasks import make_task


def median_ms(samples):
    return 1000 * statistics.median(samples)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    task = make_task("target-reach")
    world = task.world
    bare = mujoco.Renderer(world.model, 480, 640)
    # Time the two halves inside real steps: wrap the world's move and render.
    timings = {"move": [], "render": []}

    def timed(name, fn):
        def wrapper(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                timings[name].append(time.perf_counter() - t0)
        return wrapper

    world.move_ee = timed("move", world.move_ee)
    world.render = timed("render", world.render)
    step, bare_render, move, render = [], [], [], []
    actions = ["forward", "up", "backward", "down"]
    seed = 0
    while len(step) < args.repeats:
        task.reset(seed)
        timings["move"].clear()
        timings["render"].clear()
        seed += 1
        for i in range(8):
            t0 = time.perf_counter()
            task.step(actions[i % 4])
            task.observe()
            step.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            bare.update_scene(world.data, camera="top")
            bare.render()
            bare_render.append(time.perf_counter() - t0)
        move += timings["move"]
        render += timings["render"]
    # a full episode's peak memory (max RSS of this process, after warm-up)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    run_episode(task, ReferencePolicy(), 1234)
    ep_s = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ratio = median_ms(step) / (median_ms(move) + median_ms(bare_render))
    print(f"machine: {platform.node()} | {os.cpu_count()} cores | python {platform.python_version()} "
          f"| mujoco {mujoco.__version__} | MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    print(f"samples: {len(step)} steps")
    print("| part | median ms |\n|---|---|")
    print(f"| env step (move + observe) | {median_ms(step):.1f} |")
    print(f"| move inside the step (IK + ramp + physics settle) | {median_ms(move):.1f} |")
    print(f"| World.render inside the step | {median_ms(render):.1f} |")
    print(f"| bare mujoco.Renderer.render | {median_ms(bare_render):.1f} |")
    print(f"ratio step / (move + bare render) = {ratio:.2f} (aim <= 1.3)")
    print(f"one reference episode: {ep_s:.2f} s; peak RSS {rss1 / 1024:.0f} MiB "
          f"(+{(rss1 - rss0) / 1024:.1f} MiB during the episode)")


if __name__ == "__main__":
    main()
