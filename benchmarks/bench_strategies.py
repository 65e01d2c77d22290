"""Per-step cost of each prompt strategy: request bytes, requests, and harness overhead.

Runs target-reach episodes with :class:`VLMPolicy` against a local OpenAI-compatible fake
server that answers instantly (the test server of ``tests/conftest_servers.py`` with
TCP_NODELAY), through the real openai SDK over HTTP. What is timed is therefore our side only:
prompt building, overlays, image encoding, the SDK, JSON validation and logging.

    .venv/bin/python benchmarks/bench_strategies.py [--episodes 2] [--write FILE]   (Markdown; paste into docs/benchmarks.md)
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from recovlm.policies.vlm_policy import VLMPolicy  # noqa: E402
from recovlm.prompting import PRESETS, PromptBuilder  # noqa: E402
from recovlm.tasks import make_task  # noqa: E402
from recovlm.vlm import make_client  # noqa: E402
from tests.conftest_servers import make_openai_server  # noqa: E402
from tests.policies.fake_vlm import answer  # noqa: E402


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}")


def bench(task_id: str, strategy: str, episodes: int, server) -> dict:
    client = make_client("openai:bench", base_url=server.url + "/v1")
    policy = VLMPolicy(client, strategy, task_id)
    task = make_task(task_id, key_visual_elements=policy.visual_elements)
    acts, builds, sims, bytes_, reqs, http = [], [], [], [], [], []
    try:
        for ep in range(episodes):
            obs = task.reset(ep)
            policy.reset(task, ep)
            while not task.done:
                t0 = time.perf_counter()
                PromptBuilder(task, PRESETS[strategy]).plan(obs)
                builds.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                d = policy.act(obs)
                acts.append(time.perf_counter() - t0)
                bytes_.append(sum(q["request_bytes"] for q in d.queries))
                reqs.append(len(d.queries))
                http.append(sum(q["latency_s"] for q in d.queries))
                t0 = time.perf_counter()
                if d.actions is not None:  # the paper's combined move (or no move)
                    task.step_actions(d.actions)
                elif d.action is not None:
                    task.step(d.action if d.action != "stop" else task.protocol.actions[0])
                else:
                    task.move_continuous(d.move_m or (0, 0, 0), d.yaw_deg or 0.0)
                obs = task.observe()
                sims.append(time.perf_counter() - t0)
    finally:
        task.close()
    ms = lambda xs: 1000 * statistics.mean(xs)  # noqa: E731
    return {"strategy": strategy, "steps": len(acts), "requests": statistics.mean(reqs),
            "bytes": statistics.mean(bytes_), "act_ms": ms(acts), "http_ms": ms(http),
            "build_ms": ms(builds), "sim_ms": ms(sims)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="target-reach")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--write", type=Path, default=None, help="write the markdown report here")
    args = ap.parse_args()
    server = make_openai_server()
    server.default = answer
    server._httpd.RequestHandlerClass.disable_nagle_algorithm = True  # no 40 ms delayed ACKs
    try:
        rows = [bench(args.task, s, args.episodes, server) for s in PRESETS]
    finally:
        server.close()
    header = ("| strategy | requests/step | request bytes/step | policy.act ms/step | "
              "of which SDK+HTTP ms | prompt build ms (in act) | sim step+render ms |")
    lines = [header, "|" + "---|" * 7]
    for r in rows:
        lines.append(f"| {r['strategy']} | {r['requests']:.0f} | {r['bytes']:,.0f} | "
                     f"{r['act_ms']:.1f} | {r['http_ms']:.1f} | {r['build_ms']:.1f} | "
                     f"{r['sim_ms']:.1f} |")
    table = "\n".join(lines)
    print(table)
    if args.write:
        cmd = "  ".join(["    .venv/bin/python benchmarks/bench_strategies.py",
                         f"--task {args.task} --episodes {args.episodes}"])
        steps = rows[0]["steps"]
        args.write.write_text(f"""# Prompt strategies: request size and harness overhead per step

Measured {dt.date.today().isoformat()} on: {machine()}.

{cmd}

{args.task}, {args.episodes} episodes ({steps} steps per strategy), every answer from a local
OpenAI-compatible fake server that replies at once (the test server with TCP_NODELAY), through
the real openai SDK over HTTP; images are the 640x480 renders, JPEG quality 90, no resize
(the default `max_side` of 768 leaves them alone). So the times are our overhead only; a real
model adds its own latency (GPT-4o: seconds per request) on top of every request.

{table}

- *request bytes/step*: the JSON bodies the SDK sent for the step, summed over its requests;
  nearly all of it is the base64 image, which every request carries (the decomposed
  strategies send it three times per step: detector and one correction per axis).
- *policy.act*: building the messages, overlays, image encoding, the HTTP round trips,
  validation and the query log. *SDK+HTTP*: the backend's measured request latency.
- *prompt build*: the template rendering alone (measured separately; it is included in act).
- *sim step+render*: the task's step and the next observation, for scale.
- A `stop` answer is replaced by a move so every episode runs its full step budget.
- The machine is shared with other jobs (2 cores), so times vary by tens of percent between
  runs; bytes and request counts are exact.
""")
        print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
