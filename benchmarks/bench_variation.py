"""What each scene variation level does to each policy: every motion task at clean, mild and
hard with the reference controller, the literal answerer (``literal:``, strategy ``full``) and
OpenVLA through its protocol path (``--policy openvla`` against the REST stand-in of
``tests/conftest_servers.py`` on 127.0.0.1, which answers a fixed action whatever it is sent),
and the Lego suites with the reference recoverer.

Usage:
  python benchmarks/bench_variation.py motion [--episodes 20] [--seed 2027] [--tasks ...]
        [--levels clean,mild,hard] [--policies reference,literal,openvla] --out DIR
  python benchmarks/bench_variation.py motion --verify --out DIR  (re-run each cell's first episode)
  python benchmarks/bench_variation.py tasklevel [--seeds 7] [--first-seed 40] --out DIR
  python benchmarks/bench_variation.py table DIR [DIR...]  (Markdown for docs/benchmarks.md)

Each (task, level, policy) cell is written to ``DIR/<task>__<policy>__<level>.json`` as soon as
it finishes, and a cell already there is skipped, so the measurement can run in pieces. A cell
stored with fewer episodes than ``--episodes`` is topped up with the seeds it lacks, after its
first episode has been run again and reproduced exactly (``runs`` in the file says which
episodes came from which commit). The
default seeds are ones nobody tuned on (the reference recoverer's thresholds were chosen on
trial seeds 0-4). The literal answerer reads only pixels and words: where it fails at a level
but not at clean, the level changed what the pixels show, not what the words say.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # for tests.conftest_servers (the OpenVLA stand-in)

import recovlm  # noqa: E402,F401  (GL backend before mujoco)
from recovlm.eval.runner import episode_seeds, run_episode  # noqa: E402
from recovlm.eval.stats import summarize_metric  # noqa: E402
from recovlm.policies.factory import make_policy  # noqa: E402
from recovlm.tasks.registry import make_task  # noqa: E402

TASKS = ("target-reach", "lego-assembly", "rotation", "grasp-1d", "grasp-2d", "grasp-3d")
LEVELS = ("clean", "mild", "hard")
POLICIES = ("reference", "literal", "openvla")
METRIC = {"target-reach": "coverage", "lego-assembly": "final_distance_m",
          "rotation": "final_angle_error_deg", "grasp-1d": "success", "grasp-2d": "success",
          "grasp-3d": "success"}


def _policy(name: str, task_id: str, openvla_url: str | None):
    if name == "reference":
        return make_policy("reference")
    if name == "literal":
        return make_policy("vlm", strategy="full", vlm="literal:", task=task_id)
    return make_policy("openvla", openvla_url=openvla_url, task=task_id)


def motion_cell(task_id: str, level: str, policy: str, seeds: list[int],
                openvla_url: str | None) -> tuple[list[dict], dict]:
    """The episodes of one (task, level, policy) cell at these episode seeds, and the task's
    ceiling."""
    pol = _policy(policy, task_id, openvla_url)
    task = make_task(task_id, key_visual_elements=getattr(pol, "visual_elements", True),
                     variation=level)
    eps = []
    try:
        for s in seeds:
            ep = run_episode(task, pol, s)
            eps.append({"seed": s, "metrics": ep["metrics"], "policy_error": ep["policy_error"],
                        "n_steps": ep["n_steps"], "variation": ep["scenario"].get("variation"),
                        "wall_s": ep["wall_s"]})
    finally:
        task.close()
    # as JSON stores them, so a stored episode and a re-run one compare exactly
    return json.loads(json.dumps(eps)), dict(task.ceiling)


def summarize_cell(task_id: str, level: str, policy: str, seed: int, eps: list[dict],
                   ceiling: dict, runs: list[dict]) -> dict:
    """A cell file's content: per-metric means with 95% CIs (Wilson for rates) over ``eps``."""
    names = sorted(eps[0]["metrics"])
    return {"task": task_id, "level": level, "policy": policy, "metric": METRIC[task_id],
            "episodes": len(eps), "seed": seed,
            "policy_errors": sum(bool(e["policy_error"]) for e in eps),
            "summary": {n: summarize_metric(n, [e["metrics"][n] for e in eps]) for n in names},
            "median_episode_s": sorted(e["wall_s"] for e in eps)[len(eps) // 2],
            "ceiling": ceiling, "seconds": round(sum(r["seconds"] for r in runs), 1),
            "runs": runs, "episode_records": eps}


def _same_episode(a: dict, b: dict) -> bool:
    return all(a[k] == b[k] for k in ("seed", "metrics", "policy_error", "n_steps", "variation"))


def verify_cell(path: Path, cell: dict, url: str | None) -> bool:
    """Run a stored cell's first episode again at this commit; True when it reproduces
    exactly. The outcome is added to the file (``verified``), so a cell measured at an older
    commit says whether the code of today still gives its episodes."""
    again, _ = motion_cell(cell["task"], cell["level"], cell["policy"],
                           [cell["episode_records"][0]["seed"]], url)
    ok = _same_episode(again[0], cell["episode_records"][0])
    cell.setdefault("verified", []).append({"commit": _commit(), "first_episode_reproduced": ok})
    path.write_text(json.dumps(cell, indent=1))
    return ok


def measure_cell(path: Path, task_id: str, level: str, policy: str, episodes: int, seed: int,
                 url: str | None) -> dict | None:
    """Measure a cell, or top up a stored one that has fewer episodes than asked.

    The episode seeds of a run seed are a stable sequence (the first n of 20 are the n of a
    10-episode run), so a stored cell can be extended by the seeds it lacks, but only if the
    code still produces its episodes: its first episode is run again and must match exactly
    (metrics, steps, the scene's variation record); otherwise nothing is merged (None)."""
    seeds = episode_seeds(seed, episodes)
    stored, runs, ceiling = [], [], None
    if path.exists():
        cell = json.loads(path.read_text())
        stored = cell["episode_records"]
        if len(stored) >= episodes or cell["seed"] != seed:
            return cell
        runs = cell.get("runs") or [{"episodes": [0, len(stored)], "seconds": cell["seconds"],
                                     "command": cell.get("command"), "commit": None,
                                     "machine": cell.get("machine")}]
        again, _ = motion_cell(task_id, level, policy, seeds[:1], url)
        if not _same_episode(again[0], stored[0]):
            print(f"{path.name}: the stored first episode does not reproduce at this commit "
                  f"({stored[0]['metrics']} then, {again[0]['metrics']} now); not topped up. "
                  "Delete the file to measure the cell afresh.", flush=True)
            return None
    t0 = time.perf_counter()
    eps, ceiling = motion_cell(task_id, level, policy, seeds[len(stored):], url)
    runs.append({"episodes": [len(stored), episodes], "seconds": round(time.perf_counter() - t0, 1),
                 "command": " ".join(["python", *sys.argv]), "commit": _commit(),
                 "machine": f"{platform.node()} ({os.cpu_count()} cores)",
                 "reproduced_first_episode": bool(stored)})
    r = summarize_cell(task_id, level, policy, seed, stored + eps, ceiling, runs)
    path.write_text(json.dumps(r, indent=1))
    return r


def _commit() -> str | None:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def run_motion(a: argparse.Namespace) -> None:
    a.out.mkdir(parents=True, exist_ok=True)
    server = None
    url = None
    if "openvla" in a.policies.split(","):
        from tests.conftest_servers import make_openvla_server
        server = make_openvla_server()
        url = server.url
    try:
        for task_id in a.tasks.split(","):
            for level in a.levels.split(","):
                for policy in a.policies.split(","):
                    path = a.out / f"{task_id}__{policy}__{level}.json"
                    if a.verify:
                        if path.exists():
                            ok = verify_cell(path, json.loads(path.read_text()), url)
                            print(f"{path.name}: first episode "
                                  f"{'reproduced' if ok else 'DIFFERS'}", flush=True)
                        continue
                    r = measure_cell(path, task_id, level, policy, a.episodes, a.seed, url)
                    if r is None:
                        continue
                    s = r["summary"][r["metric"]]
                    print(f"{task_id} {level} {policy}: n={r['episodes']} {r['metric']} "
                          f"{s['mean']:.4g} {s['ci95']} errors {r['policy_errors']} "
                          f"({r['seconds']} s)", flush=True)
    finally:
        if server is not None:
            server.close()


def run_tasklevel(a: argparse.Namespace) -> None:
    from recovlm.tasklevel.judge import RuleJudge
    from recovlm.tasklevel.reference_recoverer import ReferencePolicy
    from recovlm.tasklevel.kind import run_suite

    a.out.mkdir(parents=True, exist_ok=True)
    for suite in ("lego-pick", "lego-place"):
        for level in a.levels.split(","):
            path = a.out / f"{suite}__reference__{level}.json"
            if path.exists():
                continue
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:
                s = run_suite(suite, ReferencePolicy(), seeds=a.seeds, seed=a.first_seed,
                              out=Path(tmp), judge=RuleJudge(), variation=level)
            r = {"task": suite, "level": level, "policy": "reference", "seeds": a.seeds,
                 "first_seed": a.first_seed, "summary": s["metrics"],
                 "per_failure_type": s["per_failure_type"], "episodes": s["episodes"],
                 "seconds": round(time.perf_counter() - t0, 1),
                 "command": " ".join(["python", *sys.argv]),
                 "machine": f"{platform.node()} ({os.cpu_count()} cores)"}
            path.write_text(json.dumps(r, indent=1))
            m = s["metrics"]
            print(f"{suite} {level}: D {m['detection']['mean']:.3f} P {m['planning']['mean']:.3f} "
                  f"false alarm {m['false_alarm']['mean']:.3f} {m['false_alarm']['ci95']} "
                  f"({r['seconds']} s)", flush=True)


def _fmt(metric: str, s: dict) -> str:
    lo, hi = s["ci95"]
    if metric in ("coverage", "success"):
        return f"{100 * s['mean']:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"
    if metric == "final_distance_m":
        return f"{1000 * s['mean']:.2f} mm [{1000 * lo:.2f}, {1000 * hi:.2f}]"
    return f"{s['mean']:.2f} [{lo:.2f}, {hi:.2f}]"


def table(dirs: list[Path]) -> str:
    cells = [json.loads(p.read_text()) for d in dirs for p in sorted(d.glob("*.json"))]
    order = {lv: i for i, lv in enumerate(LEVELS)}
    lines = ["| task | metric | level | reference | literal answerer (full) | OpenVLA stand-in | "
             "ceiling |", "|---|---|---|---|---|---|---|"]
    motion = [c for c in cells if c["task"] in TASKS]
    for task_id in TASKS:
        for level in sorted({c["level"] for c in motion if c["task"] == task_id},
                            key=order.get):
            by = {c["policy"]: c for c in motion if c["task"] == task_id and c["level"] == level}
            m = METRIC[task_id]
            cols = []
            for p in POLICIES:
                c = by.get(p)
                cols.append("-" if c is None else _fmt(m, c["summary"][m]) + f" (n={c['episodes']})"
                            + (f" ({c['policy_errors']} errors)" if c["policy_errors"] else ""))
            ceiling = next((c["ceiling"].get(m) for c in by.values()), None)
            if ceiling is not None:
                ceiling = (f"{100 * ceiling:.0f}%" if m in ("coverage", "success") else
                           f"{1000 * ceiling:.2f} mm" if m == "final_distance_m" else f"{ceiling:.2f}")
            lines.append(f"| {task_id} | {m} | {level} | {' | '.join(cols)} | "
                         f"{'-' if ceiling is None else ceiling} |")
    tl = [c for c in cells if c["task"] in ("lego-pick", "lego-place")]
    if tl:
        lines += ["", "| suite | level | trials | D | A | P | false alarms (success trials) |",
                  "|---|---|---|---|---|---|---|"]
        for c in sorted(tl, key=lambda c: (c["task"], order[c["level"]])):
            s = c["summary"]
            fa = next(r for r in c["per_failure_type"] if r["failure_type"] == "none")
            lines.append(f"| {c['task']} | {c['level']} | {c['episodes']} | "
                         f"{_fmt('success', s['detection'])} | {_fmt('success', s['analysis'])} | "
                         f"{_fmt('success', s['planning'])} | {fa['false_alarm']}/{fa['n']} = "
                         f"{_fmt('success', s['false_alarm'])} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("motion")
    m.add_argument("--episodes", type=int, default=20)
    m.add_argument("--seed", type=int, default=2027)
    m.add_argument("--tasks", default=",".join(TASKS))
    m.add_argument("--levels", default=",".join(LEVELS))
    m.add_argument("--policies", default=",".join(POLICIES))
    m.add_argument("--out", type=Path, required=True)
    m.add_argument("--verify", action="store_true",
                   help="measure nothing: run each stored cell's first episode again and say "
                        "whether it reproduces")
    t = sub.add_parser("tasklevel")
    t.add_argument("--seeds", type=int, default=7)
    t.add_argument("--first-seed", type=int, default=40)
    t.add_argument("--levels", default=",".join(LEVELS))
    t.add_argument("--out", type=Path, required=True)
    tb = sub.add_parser("table")
    tb.add_argument("out", type=Path, nargs="+", help="folders of cell files")
    a = ap.parse_args()
    if a.cmd == "motion":
        run_motion(a)
    elif a.cmd == "tasklevel":
        run_tasklevel(a)
    else:
        print(table(a.out))


if __name__ == "__main__":
    main()
