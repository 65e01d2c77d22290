"""``recovlm bench``: a sweep from a config (or the shipped ``paper``, ``smoke``...), its
overrides, dry run and cost estimate, executor and tracker.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from recovlm.cli.common import (RETRY_BUDGET_HELP, parse_ints, split_list, app, console, fail,
                                model_options, open_tracker)
from recovlm.cli.show import print_dry_run


@app.command("bench")
def bench_cmd(
    config: str = typer.Argument(..., help="Sweep config: a YAML path or a shipped name (smoke, paper)"),
    out: Path = typer.Option(Path("runs/bench"), help="Output directory (one folder per run cell)"),
    workers: int = typer.Option(1, help="Simulation worker processes (with --executor ray: simulator actors, default one per CPU of the cluster)"),
    max_concurrency: int = typer.Option(8, help="Model calls in flight at once (VLM cells)"),
    rpm: Optional[float] = typer.Option(None, help="Request limit per minute, all workers together"),
    tpm: Optional[float] = typer.Option(None, help="Token limit per minute, all workers together"),
    resume: bool = typer.Option(False, help="Continue a sweep in OUT, skipping finished episodes"),
    accept_provenance: bool = typer.Option(False, help="With --resume: add to a folder whose episodes another setup made (other MuJoCo, renderer, recovlm...; see run.json's provenance)"),
    dry_run: bool = typer.Option(False, help="Print queries, images, tokens and cost; send nothing"),
    tasks: Optional[str] = typer.Option(None, help="Only these tasks (comma-separated)"),
    policies: Optional[str] = typer.Option(
        None, help="Only these policies (comma-separated); a model spec (e.g. literal:) also "
                   "selects the cells of that model"),
    frames: Optional[bool] = typer.Option(None, help="Save frames (default: the config's save_frames)"),
    wording: Optional[str] = typer.Option(None, help="Ask every model cell in these words only: paper | recovlm (default: each group's wording)"),
    judge: Optional[str] = typer.Option(None, help="Task-level model cells: who grades A (BACKEND:MODEL or 'rule') where a group names no judge; without it each model grades itself (marked self-judged)"),
    base_url: Optional[str] = typer.Option(None, help="OpenAI-compatible server URL for the model cells"),
    cache: Optional[Path] = typer.Option(None, help="VLM response cache file (SQLite)"),
    cache_mode: Optional[str] = typer.Option(None, help="use | refresh | replay"),
    openvla_url: Optional[str] = typer.Option(None, help="OpenVLA server URL for openvla cells"),
    openpi_url: Optional[str] = typer.Option(None, help="openpi policy server (ws://HOST:PORT) for openpi cells"),
    timeout: Optional[float] = typer.Option(None, help="Seconds per model/OpenVLA request (model and openvla cells)"),
    retry_budget: Optional[float] = typer.Option(None, help=RETRY_BUDGET_HELP),
    executor: Optional[str] = typer.Option(None, help="Where episodes run: local (worker processes here) | ray (a Ray cluster; pip install 'recovlm\\[ray]'); default: the config's executor, else local"),
    address: Optional[str] = typer.Option(None, help="With --executor ray: the cluster (auto, ray://host:10001); default: the config's address, else a Ray started here"),
    episodes: Optional[int] = typer.Option(None, help="Episodes per cell in every group (task-level cells: trial seeds per structure set and failure type)"),
    seed: Optional[int] = typer.Option(None, help="The run seed of every group (a group's own seeds list is dropped)"),
    seeds: Optional[str] = typer.Option(None, help="Several run seeds for every group, comma-separated (one cell per seed)"),
    strategies: Optional[str] = typer.Option(None, help="The prompt strategies of every model group, comma-separated (e.g. decomposed,full+wording=paper)"),
    models: Optional[str] = typer.Option(None, help="The models of every model group, comma-separated BACKEND:MODEL specs"),
    variation: Optional[str] = typer.Option(None, help="The scene variation levels of every group, comma-separated: clean | mild | hard"),
    log: Optional[str] = typer.Option(None, "--log", help="Also send every episode's metrics to tensorboard (OUT/tensorboard) or wandb (WANDB_MODE=offline keeps it on disk); pip install 'recovlm\\[log]'"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print only where the results are"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Print the full tables (they are always written to OUT/tables.md)"),
) -> None:
    """Run a sweep (tasks x policies x strategies x models x seeds) from a config; write tables."""
    from recovlm.eval.outdir import accept_provenance_changes

    accept_provenance_changes(accept_provenance)
    check_bench_counts(workers, max_concurrency, rpm, tpm, quiet, verbose)
    overrides = dict(episodes=episodes, seed=seed, seeds=parse_ints(seeds, "--seeds"), **{
        k: split_list(v) for k, v in (("strategies", strategies), ("models", models), ("variation", variation))})
    plan = load_bench_plan(config, tasks, policies, base_url, openvla_url, wording, judge, overrides)
    # the command line's transport, the config's cache filling in where it says none
    transport = model_options(base_url=base_url, cache=cache or plan.config.cache,
                              cache_mode=cache_mode or plan.config.cache_mode, timeout=timeout,
                              retry_budget=retry_budget)
    executor = check_executor(executor or plan.config.executor, address or plan.config.address)
    if not announce_plan(plan, dry_run):
        return
    check_cache(transport.cache, transport.cache_mode, plan)
    from recovlm.eval.options import BenchOptions

    opts = BenchOptions(workers=workers, max_concurrency=max_concurrency, rpm=rpm, tpm=tpm,
                        resume=resume, save_frames=frames, model=transport, openvla_url=openvla_url,
                        openpi_url=openpi_url, executor=executor, address=address)
    tracker = open_tracker(log, out, plan.config.name, {"config": str(plan.source), **opts.as_json()})
    print_sweep_result(run_sweep(plan, out, opts, tracker), out, "quiet" if quiet else
                       "verbose" if verbose else "summary")


def check_bench_counts(workers: int, max_concurrency: int, rpm: Optional[float],
                       tpm: Optional[float], quiet: bool, verbose: bool) -> None:
    if workers < 1 or max_concurrency < 1:
        fail("--workers and --max-concurrency must be at least 1")
    if (rpm is not None and rpm <= 0) or (tpm is not None and tpm <= 0):
        fail("--rpm and --tpm must be positive")
    if quiet and verbose:
        fail("--quiet and --verbose: give one")


def announce_plan(plan, dry_run: bool) -> bool:
    """Say what the plan merged and skipped; with ``dry_run`` print what it would send. True
    when the sweep is to run (a plan with nothing runnable is one line)."""
    for line in plan.merged:
        console.print(f"[yellow]merged[/] {line}")
    for c in plan.skipped:
        console.print(f"[yellow]skip[/] {c.key}: {c.skip}")
    if dry_run:
        print_dry_run(plan)
        return False
    if not plan.runnable:
        fail(f"{plan.source}: no runnable cell (all {len(plan.cells)} skipped)")
    return True


def cell_headline(key: str, summary: dict) -> str:
    """One line for a cell: its task's headline metric (the task-level suites: D, A, P) with
    its 95% interval and n."""
    from recovlm.eval.compare import task_metrics

    metrics = summary.get("metrics") or {}
    # a task this checkout lacks, a lego-build: its first metric
    names = task_metrics(summary.get("task", "")) or list(metrics)[:1]
    parts = []
    for name in names:
        m = metrics.get(name) or {}
        if m.get("mean") is None:
            continue
        lo, hi = (m.get("ci95") or [None, None])[:2]
        ci = f" [{lo:.3g}, {hi:.3g}]" if lo is not None and hi is not None else ""
        parts.append(f"{name} {m['mean']:.3g}{ci}")
    n = summary.get("episodes")
    return f"{key}: {', '.join(parts) or 'no metric'}" + (f" (n={n})" if n is not None else "")


def print_sweep_result(result, out: Path, detail: str = "summary") -> None:
    """What a sweep did: ``verbose`` prints its tables, ``summary`` (the default) one line per
    cell run, ``quiet`` neither; then its failed episodes or cells, and where everything is. A
    sweep with failures exits 1 (resume runs only what failed)."""
    from rich.markup import escape

    if detail == "verbose":
        console.print((Path(out) / "tables.md").read_text(encoding="utf-8"), markup=False)
    elif detail == "summary":
        for key, summary in sorted(result.cells.items()):
            console.print(cell_headline(key, summary), markup=False)
    for key, msg in result.errors.items():
        console.print(f"[red]error[/] {escape(key)}: {escape(msg)}")
    console.print(f"{result.ran_text()} run in {result.wall_s:.1f} s; "
                  f"results in {out}/ (tables.md, table_*.csv, one folder per cell); "
                  f"`recovlm report {out}` for the report")
    if result.errors:
        fail(f"{len(result.errors)} episodes or cells failed (listed above) and were not recorded; "
             "fix the cause and rerun with --resume", code=1)


def load_bench_plan(config: str, tasks: Optional[str], policies: Optional[str],
                    base_url: Optional[str], openvla_url: Optional[str],
                    wording: Optional[str] = None, judge: Optional[str] = None,
                    overrides: Optional[dict] = None):
    """The sweep's plan (with the command line's ``overrides`` of its groups), its URLs
    checked; a bad config, override or URL is one line."""
    from recovlm.eval.config import ConfigError, load_plan
    from recovlm.vlm.urls import URLError, check_url

    try:
        plan = load_plan(config, split_list(tasks), split_list(policies), wording, judge, overrides)
        for url, name in ((base_url, "--base-url"), (openvla_url, "--openvla-url"),
                          (plan.config.base_url, "base_url in the config")):
            if url is not None:
                check_url(url, name)
    except (ConfigError, URLError) as err:
        fail(str(err))
    return plan


def check_executor(name: Optional[str], address: Optional[str]) -> str:
    """The executor's name, checked: ``ray`` needs Ray installed (one line saying how)."""
    from recovlm.eval.executors import EXECUTORS

    name = name or "local"
    if name not in EXECUTORS:
        fail(f"--executor must be one of {', '.join(EXECUTORS)}; got {name!r}")
    if address and name != "ray":
        fail("--address names a Ray cluster: it needs --executor ray")
    if name == "ray":
        from recovlm.eval.executors.ray import RayUnavailableError, import_ray

        try:
            import_ray()
        except RayUnavailableError as err:
            fail(str(err))
    return name


def check_cache(cache_file, cache_mode: Optional[str], plan) -> None:
    """Open the response cache once, here, when a model cell will use it: a cache that
    cannot be read is one line before anything runs."""
    if not cache_file or not any(c.model for c in plan.runnable):
        return
    from recovlm.vlm.base import VLMError
    from recovlm.vlm.cache import ResponseCache

    try:
        ResponseCache(cache_file, cache_mode or "use").close()
    except (VLMError, ValueError) as err:
        fail(str(err))


def run_sweep(plan, out: Path, opts, tracker=None):
    """Run the sweep with progress (a bar on a terminal, plain lines otherwise), each landed
    episode and finished cell also sent to ``tracker``."""
    from recovlm.eval.bench import run_bench
    from recovlm.eval.outdir import OutputDirError
    from recovlm.eval.progress import progress_for

    progress = progress_for(console, "bench")
    left: dict[str, int] = {}

    def landed(key: str, record: dict) -> None:
        progress.advance(key, record)
        if tracker is not None:
            tracker.episode(key, record)

    try:
        with progress:
            result = run_bench(plan, Path(out), opts, on_cells=left.update,
                               on_start=lambda total, already: progress.start(total, already, left),
                               on_episode=landed, on_running=progress.running)
        if tracker is not None:
            for key, summary in result.cells.items():
                tracker.summary(key, summary)
        return result
    except OutputDirError as err:
        fail(str(err))
    except RuntimeError as err:  # an executor that cannot run (no cluster, no free CPU)
        from recovlm.eval.executors.ray import RayUnavailableError

        if not isinstance(err, RayUnavailableError):
            raise
        fail(str(err))
    finally:
        if tracker is not None:
            tracker.close()
