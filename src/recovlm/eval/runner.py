"""The episode loop and the pieces of a run folder.

``run_episode`` is the data flow of the whole project in one place: reset the seeded task,
ask the policy, apply its decision, log everything, and compute metrics from the simulator.
A run of N episodes (:func:`recovlm.eval.motion_kind.run_episodes`, a sweep's motion cells)
goes through the harness's one log (:mod:`recovlm.eval.cellrun`), which writes
``episodes.jsonl`` (appended and fsynced per episode, so a crash loses nothing finished)
and ``summary.json``; the episode writes its frames as JPEG files.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import imageio.v3 as iio

from recovlm.eval.outdir import OutputDirError, check_identity
from recovlm.eval.records import (EpisodeLogError, read_episodes, repair_tail)
from recovlm.eval.stats import summarize_metric
from recovlm.policies.base import Decision, Policy
from recovlm.seeding import episode_seeds  # noqa: F401  (where the harness's users find it)
from recovlm.tasks.base import MotionTask, Observation
from recovlm.vlm.base import VLMError

#: errors that end the whole run rather than one episode: a model or server that failed after
#: its retries (or refused the key, or a replay cache that lacks the answer). The episode in
#: flight is not logged, so ``--resume`` runs it again once the cause is fixed; recording it as
#: a "stop" would turn an outage into results.
FATAL_ERRORS = (VLMError,)



@dataclass
class MotionRun:
    """What ``recovlm run`` runs for a motion task, in the simulator or on a robot: the
    episode source, the policy, the run's meta and identity (what its folder's results are
    results of), the progress label, and the exit code of an outage."""

    env: Any
    policy: Any
    meta: dict
    identity: dict
    label: str
    outage_code: int = 2
    #: asked of the operator before each episode (``{seed}`` is its seed), waiting for Enter;
    #: ``None``: nothing is asked
    operator_prompt: str | None = None


def is_outage(err: BaseException) -> bool:
    """A model or server that failed after its retries (or refused the key, or a replay
    cache without the answer, or a cache that cannot be read): the run or sweep stops, and
    the episode is not recorded. A parse failure is not one: it is the model's answer."""
    from recovlm.vlm.base import ParseError
    return isinstance(err, FATAL_ERRORS) and not isinstance(err, ParseError)


def _save_frames(obs: Observation, frames_dir: Path | None, step: int, root: Path | None) -> dict[str, str]:
    if frames_dir is None:
        return {}
    paths = {}
    try:
        frames_dir.mkdir(parents=True, exist_ok=True)
        for cam, image in obs.images.items():
            path = frames_dir / f"step{step:02d}_{cam}.jpg"
            iio.imwrite(path, image, quality=90)
            paths[cam] = str(path.relative_to(root)) if root else str(path)
    except OSError as err:  # a full disk or a read-only frames/ folder ends the run, not one episode
        raise OutputDirError(f"cannot write frames to {frames_dir}: {err.strerror or err} "
                             "(pass --no-frames to run without them)") from None
    return paths


def best_step(task: MotionTask, metric_rows: list[dict[str, float]]) -> dict[str, Any]:
    """The step where each metric was best (index 0 is the start state)."""
    best: dict[str, Any] = {}
    for name in metric_rows[0]:
        vals = [row.get(name) for row in metric_rows]
        valid = [(i, v) for i, v in enumerate(vals) if v is not None]
        pick = min if task.lower_is_better.get(name, False) else max
        i, v = pick(valid, key=lambda iv: iv[1])
        best[name] = {"value": v, "step": i}
    return best


def run_episode(task: MotionTask, policy: Policy, seed: int, frames_dir: Path | None = None,
                root: Path | None = None) -> dict[str, Any]:
    t0 = time.perf_counter()
    obs = task.reset(seed)
    policy.reset(task, seed)
    start_metrics = task.metrics()
    frames0 = _save_frames(obs, frames_dir, 0, root)
    steps: list[dict[str, Any]] = []
    metric_rows = [start_metrics]
    events: list[str] = []
    policy_error: str | None = None
    while not task.done:
        try:
            decision = policy.act(obs)
        except FATAL_ERRORS:
            raise  # retrying the next episode cannot help: stop the run, keep what is finished
        except Exception as err:  # a failing policy ends the episode, it does not lose the run
            policy_error = f"{type(err).__name__}: {err}"
            decision = Decision(action="stop", info={"error": policy_error})
            events.append(f"step {task.step_index}: policy error, stopping: {err}")
        if decision.actions is not None:
            outcome = task.step_actions(decision.actions)
        elif decision.action is not None:
            outcome = task.step(decision.action)
        else:
            outcome = task.move_continuous(decision.move_m or (0, 0, 0), decision.yaw_deg or 0.0)
        # the episode's last observation only when its frame is kept: no policy reads it,
        # and it is a render per camera (about a tenth of a short episode's frames)
        if not task.done or frames_dir is not None:
            obs = task.observe()
        frames = _save_frames(obs, frames_dir, len(steps) + 1, root)
        if outcome.contacts:
            events.append(f"step {len(steps) + 1}: robot touched {', '.join(outcome.contacts)}")
        events.extend(f"step {len(steps) + 1}: {e}" for e in outcome.events)
        steps.append({
            "step": len(steps) + 1, "action": outcome.action, "step_size": outcome.step_size,
            "requested": outcome.requested, "achieved": outcome.achieved,
            "contacts": outcome.contacts, "events": outcome.events, "metrics": outcome.metrics,
            "decision": {"action": decision.action,
                         "actions": list(decision.actions) if decision.actions is not None else None,
                         "move_m": decision.move_m,
                         "yaw_deg": decision.yaw_deg, "info": decision.info},
            "queries": decision.queries, "frames": frames,
        })
        metric_rows.append(outcome.metrics)
    final = task.metrics() | (policy.episode_metrics(steps, start_metrics)  # a monitor's
                              if hasattr(policy, "episode_metrics") else {})
    return {
        "task": task.id, "policy": policy.id, "strategy": policy.strategy,
        "model": getattr(policy, "model_name", None), "seed": seed,
        "variation": getattr(getattr(task, "variation", None), "level", "clean"),
        "scenario": task.scenario, "visual_elements": list(task.enabled_elements),
        "metrics": final, "start_metrics": start_metrics, "best": best_step(task, metric_rows),
        "ceiling": dict(getattr(task, "ceiling", {})), "n_steps": len(steps),
        "stopped_early": bool(steps and steps[-1]["action"] == "stop"),
        "parse_failures": sum(1 for s in steps for q in s["queries"] if q.get("parse_failure")),
        "policy_error": policy_error,
        "events": events, "start_frames": frames0, "steps": steps,
        "wall_s": round(time.perf_counter() - t0, 3),
    }


def summarize(episodes: list[dict[str, Any]], meta: dict[str, Any]) -> dict[str, Any]:
    """``summary.json``: the run's identity and each metric's mean with its 95% CI."""
    names = sorted({k for ep in episodes for k in ep["metrics"]})
    metrics = {n: summarize_metric(n, [ep["metrics"].get(n) for ep in episodes]) for n in names}
    best = {n: summarize_metric(n, [ep["best"][n]["value"] for ep in episodes if n in ep.get("best", {})])
            for n in names}
    ceiling = episodes[0].get("ceiling", {}) if episodes else {}
    # Tasks whose key visual element comes from an object detector say which one; the default
    # is an oracle (exact boxes from segmentation), and results must not hide that.
    detectors = sorted({ep.get("scenario", {}).get("detector") for ep in episodes} - {None})
    if detectors:
        meta = {**meta, "detector": ", ".join(detectors),
                "detector_is_oracle": any(ep.get("scenario", {}).get("detector_is_oracle") for ep in episodes)}
    # the scene variation level of every cell is in its summary (older runs: clean)
    levels = sorted({ep.get("variation") or "clean" for ep in episodes})
    meta = {"variation": meta.get("variation") or (levels[0] if len(levels) == 1 else
                                                   ",".join(levels) or "clean"), **meta}
    wording = strategy_wording(meta.get("strategy"), meta.get("policy"))
    if wording:  # whose words asked the model (a strategy file may say it, not only its name)
        meta = {**meta, "wording": wording}
    return {**meta, "episodes": len(episodes), "metrics": metrics, "best_step_metrics": best,
            "ceiling": ceiling, "parse_failures": sum(ep.get("parse_failures", 0) for ep in episodes),
            "policy_errors": sum(1 for ep in episodes if ep.get("policy_error")),
            "seeds": [ep["seed"] for ep in episodes]}


def strategy_wording(strategy: Any, policy: str | None = "vlm") -> str | None:
    """``paper`` or ``recovlm``: the wording of a prompt strategy (a name, a spec string or a
    file); ``None`` for a policy that is not asked in words or a label that is no strategy."""
    if policy not in (None, "vlm") or not strategy:
        return None
    from recovlm.prompting.strategy import get_strategy

    try:
        return get_strategy(strategy).wording
    except (ValueError, OSError):  # a task-level strategy name, or a file no longer there
        return "paper" if "wording=paper" in str(strategy) else None


def prepare_output(out: Path, resume: bool, save_frames: bool = False) -> Path:
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        raise OutputDirError(f"cannot write to output directory {out}: {err.strerror or err}") from err
    if save_frames:
        frames = out / "frames"
        try:
            frames.mkdir(exist_ok=True)
            probe = frames / ".write-test"
            probe.write_text("ok")
            probe.unlink()
        except OSError as err:
            raise OutputDirError(f"cannot write frames to {frames}: {err.strerror or err} "
                                 "(pass --no-frames to run without them)") from None
    log = out / "episodes.jsonl"
    if log.exists() and read_log(log) and not resume:
        raise OutputDirError(f"{log} already holds episodes; pass --resume to continue that run "
                             "or choose another --out")
    return out


def read_log(log: Path) -> list[dict[str, Any]]:
    """:func:`read_episodes`, with a damaged log as an :class:`OutputDirError`."""
    try:
        return read_episodes(log)
    except (EpisodeLogError, OSError) as err:
        raise OutputDirError(str(err)) from None


def run_identity(meta: dict[str, Any], seed: int, options: dict[str, Any] | None = None,
                 kind: str = "motion", strategy: Any = None) -> dict[str, Any]:
    """What a run folder's results are results of (see :mod:`recovlm.eval.outdir`): for a
    motion run the strategy's parts too (its content), so a preset whose loop changed, a
    spec string that names other parts, or a strategy file that calls itself ``full`` with
    other parts, is not resumed into the folder. ``strategy``: the strategy the policy runs
    (a :class:`~recovlm.prompting.strategy.Strategy`, or the spec string or file it was made
    from); by default the one ``meta["strategy"]`` names."""
    identity = {"kind": kind, "task": meta.get("task"), "policy": meta.get("policy"),
                "strategy": meta.get("strategy"), "model": meta.get("model"), "seed": seed,
                "options": {k: v for k, v in sorted((options or {}).items()) if v is not None}}
    if meta.get("endpoint"):  # a model is its name and its server (none: the official API)
        identity["endpoint"] = meta["endpoint"]
    if kind == "motion" and (strategy is not None or meta.get("strategy")):
        from recovlm.prompting.strategy import get_strategy
        try:
            parts = get_strategy(strategy if strategy is not None else meta["strategy"]).parts()
        except (ValueError, OSError):  # a policy's own strategy label (not a prompt strategy)
            return identity
        identity["strategy_parts"] = parts
    return identity


def open_run(out: Path, identity: dict[str, Any], resume: bool, save_frames: bool = False) -> list[dict]:
    """Check ``out`` for a run with ``identity`` (the caller holds its lock): writable, not
    holding another run, the log readable; a torn last line is cut. Returns the records."""
    out = prepare_output(out, resume, save_frames)
    log = out / "episodes.jsonl"
    records = read_log(log)
    check_identity(out, identity, records)
    if log.exists():
        try:
            repair_tail(log)
        except OSError as err:
            raise OutputDirError(f"cannot repair {log}: {err.strerror or err}") from None
    return records


# Building blocks of a motion run (recovlm.eval.motion_kind), in this process or a worker's.
def episode_frames_dir(out: Path, index: int) -> Path:
    return Path(out) / "frames" / f"ep{index:03d}"


def episode_record(index: int, record: dict[str, Any], meta: dict[str, Any]) -> dict[str, Any]:
    """The logged form of an episode: its index first, run identity filled in from ``meta``."""
    return {"episode": index, **record,
            **{k: v for k, v in meta.items() if k not in record or record[k] is None}}
