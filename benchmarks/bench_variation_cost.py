"""What a scene variation level costs per step: a move plus the observation a policy gets
(render, sensor, overlay), at clean, mild and hard, for every motion task.

Usage: python benchmarks/bench_variation_cost.py [--episodes 3] [--steps 10] [--tasks ...]

The levels run step by step side by side (the same seed and actions at clean, mild and hard,
back to back), and the slowdown is the median of the paired per-step ratios, so a machine
busy with other work slows the levels alike. Each step is timed twice: wall clock, and the
process's CPU time (every thread, the CPU renderer's included), which a loaded machine
disturbs far less than the wall clock (a step waiting for a core costs wall time, not CPU). Light, cameras and textures are drawn and uploaded once per episode
(in ``reset``), so they show in the reset time, not the step time; the sensor (blur, noise,
JPEG) runs on every frame and is what a step pays. The renders alone (the scene: light,
surfaces, distractors) and the sensor alone are timed too, after each step, so the table
says which of the two a step's extra cost is. Prints a Markdown table of medians.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import recovlm  # noqa: F401  (GL backend before mujoco)
from recovlm.tasks.registry import make_task

TASKS = ("target-reach", "lego-assembly", "rotation", "grasp-1d", "grasp-2d", "grasp-3d")
LEVELS = ("clean", "mild", "hard")


def median(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[len(xs) // 2]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--tasks", default=",".join(TASKS))
    a = ap.parse_args()
    print(f"`{' '.join(['python', *sys.argv])}` on {platform.node()} ({os.cpu_count()} cores), "
          f"{a.episodes} episodes x {a.steps} steps per level, medians:\n")
    print("| task | clean step (ms) | mild step (ms) | hard step (ms) | mild / clean (paired) | "
          "hard / clean (paired) | CPU: mild / clean | CPU: hard / clean | "
          "CPU, renders alone: mild / clean | hard / clean | sensor CPU per frame, mild / hard "
          "(ms) | reset clean / mild / hard (ms) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    pooled: dict[str, list[float]] = {"wall": [], "cpu": [], "render": []}
    for task_id in a.tasks.split(","):
        wall, cpu, resets, render, sensor = measure_task(task_id, a.episodes, a.steps)
        ms = {lv: 1000 * median(wall[lv]) for lv in LEVELS}
        # the slowdown is the median of paired ratios: the same step at two levels, run back
        # to back, so a machine busy with other work slows both
        ratio = {lv: median([x / c for x, c in zip(wall[lv], wall["clean"])]) for lv in LEVELS}
        cpu_ratio = {lv: median([x / c for x, c in zip(cpu[lv], cpu["clean"])]) for lv in LEVELS}
        render_ratio = {lv: median([x / c for x, c in zip(render[lv], render["clean"])])
                        for lv in LEVELS}
        for lv in ("mild", "hard"):
            pooled["wall"].append(ratio[lv])
            pooled["cpu"].append(cpu_ratio[lv])
            pooled["render"].append(render_ratio[lv])
        rs = " / ".join(f"{1000 * median(resets[lv]):.0f}" for lv in LEVELS)
        print(f"| {task_id} | {ms['clean']:.1f} | {ms['mild']:.1f} | {ms['hard']:.1f} | "
              f"{ratio['mild']:.3f} | {ratio['hard']:.3f} | {cpu_ratio['mild']:.3f} | "
              f"{cpu_ratio['hard']:.3f} | {render_ratio['mild']:.3f} | {render_ratio['hard']:.3f} | "
              f"{1000 * median(sensor['mild']):.2f} / {1000 * median(sensor['hard']):.2f} | {rs} |",
              flush=True)
    print(f"\nmedian over the {len(pooled['wall'])} task-level pairs: wall "
          f"{median(pooled['wall']):.3f} (range {min(pooled['wall']):.3f}-"
          f"{max(pooled['wall']):.3f}), CPU {median(pooled['cpu']):.3f} (range "
          f"{min(pooled['cpu']):.3f}-{max(pooled['cpu']):.3f}), CPU of the renders alone "
          f"{median(pooled['render']):.3f} (range {min(pooled['render']):.3f}-"
          f"{max(pooled['render']):.3f}); load average "
          f"{os.getloadavg()[0]:.1f}")


def measure_task(task_id: str, episodes: int, steps: int):
    """Per-step wall and CPU seconds at each level, and reset seconds, for one task: the
    same seed and actions at every level, step by step back to back."""
    tasks = {lv: make_task(task_id, variation=lv) for lv in LEVELS}
    wall: dict[str, list[float]] = {lv: [] for lv in LEVELS}
    cpu: dict[str, list[float]] = {lv: [] for lv in LEVELS}
    resets: dict[str, list[float]] = {lv: [] for lv in LEVELS}
    render: dict[str, list[float]] = {lv: [] for lv in LEVELS}
    sensor: dict[str, list[float]] = {lv: [] for lv in LEVELS}
    try:
        for ep in range(episodes):
            for lv, task in tasks.items():
                t0 = time.perf_counter()
                task.reset(1000 + ep)
                resets[lv].append(time.perf_counter() - t0)
            acts = tasks["clean"].protocol.actions
            for k in range(min(steps, tasks["clean"].protocol.max_steps - 1)):
                for lv, task in tasks.items():  # the same step at each level, back to back
                    t0, c0 = time.perf_counter(), time.process_time()
                    task.step(acts[k % 2])  # back and forth: the scene stays in view
                    task.observe()
                    cpu[lv].append(time.process_time() - c0)
                    wall[lv].append(time.perf_counter() - t0)
                    c0 = time.process_time()  # the renders alone: the scene's cost
                    frames = {cam: task.world.render(cam) for cam in task.cameras}
                    render[lv].append(time.process_time() - c0)
                    c0 = time.process_time()  # and the simulated camera's, per frame
                    task.variation.sensor(frames, 1000 + ep, k)
                    sensor[lv].append((time.process_time() - c0) / len(frames))
    finally:
        for task in tasks.values():
            task.close()
    return wall, cpu, resets, render, sensor


if __name__ == "__main__":
    main()
