"""CPU per segmentation read-out: MuJoCo's ``Renderer`` (object id and type per pixel) against
:meth:`recovlm.sim.render.OffscreenRenderer.geom_ids` (a geom id per pixel), same scene, same
camera, and an RGB frame beside them for scale.

Usage: python benchmarks/bench_segmentation.py [--task grasp-3d] [--repeats 7] [--calls 20]

Each repeat times ``calls`` read-outs of each kind with ``time.process_time`` (this process's
CPU, llvmpipe's threads included) and the medians and their ratio are printed with the
command and machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import recovlm  # noqa: F401  (GL backend before mujoco)
from recovlm.tasks.registry import make_task


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="grasp-3d")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--calls", type=int, default=20)
    args = ap.parse_args()
    task = make_task(args.task)
    task.reset(2)
    w, r = task.world, task.world.renderer
    cam = task.cameras[0]

    def mujoco_segmentation():
        r.update_scene(w.data, camera=cam, scene_option=w._scene_option)
        r.enable_segmentation_rendering()
        try:
            return r.render()
        finally:
            r.disable_segmentation_rendering()

    kinds = {"MuJoCo segmentation": mujoco_segmentation,
             "geom_ids": lambda: w.render_geom_ids(cam), "RGB frame": lambda: w.render(cam)}
    for f in kinds.values():
        f()
    ms: dict[str, list[float]] = {k: [] for k in kinds}
    for _ in range(args.repeats):
        for name, f in kinds.items():
            t0 = time.process_time()
            for _ in range(args.calls):
                f()
            ms[name].append((time.process_time() - t0) / args.calls * 1e3)
    task.close()
    print(f"Command: `python benchmarks/bench_segmentation.py --task {args.task} "
          f"--repeats {args.repeats} --calls {args.calls}`  ")
    print(f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}, MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}, "
          f"load {os.getloadavg()[0]:.2f}\n")
    print(f"| read-out ({args.task}, camera {cam}) | CPU ms per call (median, range) |")
    print("|---|---|")
    for name, v in ms.items():
        print(f"| {name} | {statistics.median(v):.1f} ({min(v):.1f}-{max(v):.1f}) |")
    ratio = statistics.median(ms["geom_ids"]) / statistics.median(ms["MuJoCo segmentation"])
    print(f"\ngeom_ids / MuJoCo segmentation: {ratio:.2f}")


if __name__ == "__main__":
    main()
