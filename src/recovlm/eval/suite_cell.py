"""A task-level cell of a sweep (``lego-pick``, ``lego-place``): the suite runner behind the
sweep's cell interface.

The sweep hands a cell here instead of to the episode pool because a suite is its own
crash-safe loop (:func:`recovlm.tasklevel.suite.run_suite`: one fsynced line per sample,
``--resume`` runs only the samples not in the log) and writes the same files as
``recovlm run lego-pick``. A cell's ``episodes`` is read as the number of trial seeds per
(failure type, structure set) and its seed as the first one, as ``recovlm run lego-pick
--episodes N --seed S`` does (the paper: seeds 0-4 x 3 structure sets).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from recovlm.eval.config import BenchConfig, Cell
from recovlm.eval.options import BenchOptions
from recovlm.eval.wiring import cell_endpoint, cell_identity, wrap_policy_client
from recovlm.vlm.options import ModelOptions


def _repeats(cell: Cell) -> int:
    from recovlm.tasklevel.recoverers import DEFAULT_REPEATS

    return int(dict(cell.options).get("repeats", DEFAULT_REPEATS))


def suite_trial_counts(cell: Cell, out: Path, resume: bool) -> tuple[int, int]:
    """(samples of a task-level cell: trials x repeats, of which already in its log when
    resuming). (0, 0) when the cell's options do not name a suite; running it says why."""
    from recovlm.tasklevel.suite import sample_counts

    o = dict(cell.options)
    try:
        return sample_counts(cell.task, cell.episodes, cell.seed, o.get("structure_sets"),
                             o.get("failures"), _repeats(cell),
                             Path(out) / cell.key / "episodes.jsonl", resume)
    except (ValueError, TypeError):
        return 0, 0


def suite_model_options(cell: Cell, opts: BenchOptions, cfg: BenchConfig) -> ModelOptions:
    """The cell's model with the sweep's transport: ``base_url``, ``cache`` and ``cache_mode``
    from the command line, else the config; ``timeout`` and ``retry_budget`` from the command
    line, for model cells; ``image_max_side`` from the group's options."""
    transport = opts.model
    uses_model = cell.model is not None
    return ModelOptions.build(
        spec=cell.model, base_url=transport.base_url or cfg.base_url,
        cache=transport.cache or cfg.cache,
        cache_mode=transport.cache_mode or cfg.cache_mode or "use",
        timeout=transport.timeout if uses_model else None,
        retry_budget=transport.retry_budget if uses_model else None,
        image_max_side=dict(cell.options).get("image_max_side"))


def suite_render_keys(cell: Cell) -> list[Any]:
    """The trials a task-level cell needs (render jobs for the sweep's physics workers);
    none when its options do not name a suite (running it says why)."""
    from recovlm.tasklevel.suite import render_keys

    o = dict(cell.options)
    try:
        return render_keys(cell.task, cell.episodes, cell.seed, o.get("structure_sets"),
                           o.get("failures"), variation=cell.variation)
    except (ValueError, TypeError):
        return []


def model_limiter(opts: BenchOptions) -> Any:
    """The sweep's ``--rpm``/``--tpm`` for the task-level cells' model calls, which run in
    this process (None: no limits)."""
    if not (opts.rpm or opts.tpm):
        return None
    from recovlm.eval.ratelimit import RateLimiter

    return RateLimiter(opts.rpm, opts.tpm)


def run_task_level(cell: Cell, out: Path, opts: BenchOptions, cfg: BenchConfig,
                   on_trial: Callable[[dict[str, Any]], None] | None = None,
                   pool: Any = None) -> dict[str, Any]:
    """Run a task-level cell into ``out/<cell key>`` and return its summary.

    The model and its transport are :func:`suite_model_options`. A group's ``options`` may
    hold ``structure_sets`` and ``failures`` (lists, to run part of a suite),
    ``replan_rounds``, ``image_max_side``, ``judge`` (``rule`` or ``BACKEND:MODEL``; default
    the cell's model, the rule judge for the reference), ``repeats`` (samples per trial
    conversation) and ``sampling`` (``release`` | ``greedy``). ``pool``: the sweep's physics
    workers (:func:`recovlm.tasklevel.suite.physics_pool`), shared by its suite cells.
    """
    from recovlm.tasklevel.recoverers import DEFAULT_REPLAN_ROUNDS, make_judge, make_recoverer
    from recovlm.tasklevel.suite import run_suite

    o = dict(cell.options)
    model = suite_model_options(cell, opts, cfg)
    rec = make_recoverer(cell.policy, cell.strategy, model,
                         replan_rounds=int(o.get("replan_rounds", DEFAULT_REPLAN_ROUNDS)),
                         sampling=o.get("sampling"))
    judge = make_judge(cell.policy, o.get("judge"), model)
    limiter = model_limiter(opts)
    for user in (rec, judge):  # the sweep's rate limits hold for the recoverer and its judge
        wrap_policy_client(user, limiter)
    cell_out = out / cell.key
    cell_out.mkdir(parents=True, exist_ok=True)
    return run_suite(cell.task, rec, seeds=cell.episodes, seed=cell.seed, out=cell_out,
                     resume=opts.resume, structure_sets=o.get("structure_sets"),
                     failures=o.get("failures"), on_trial=on_trial, judge=judge,
                     repeats=_repeats(cell),
                     identity=cell_identity(cell, cell_endpoint(cell, opts, cfg.base_url)),
                     workers=opts.workers, variation=cell.variation, pool=pool,
                     concurrency=opts.max_concurrency if cell.model is not None else 1)
