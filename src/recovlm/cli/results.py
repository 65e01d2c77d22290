"""Commands over finished runs: ``compare`` (a leaderboard), ``export`` (training data),
``generate`` (labelled failures at scale), ``report`` (the HTML report).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from recovlm.cli.common import split_list, app, console, fail
from recovlm.cli.sweep import check_executor, load_bench_plan, print_sweep_result, run_sweep


@app.command("compare")
def compare_cmd(
    runs: list[Path] = typer.Argument(..., help="Run folders: sweeps (recovlm bench --out) or single runs (recovlm run --out); the first one's first row is the baseline of the paired differences"),
    out: Path = typer.Option(Path("runs/compare"), help="Where leaderboard.md, .html and .csv go"),
) -> None:
    """A leaderboard of the models and strategies in RUNS: each task's metric with its CI,
    costs per episode and per success, paired differences on shared seeds, the paper's rows."""
    from recovlm.eval.compare import build, markdown, write
    from recovlm.eval.records import EpisodeLogError

    missing = [str(r) for r in runs if not r.is_dir()]
    if missing:
        fail(f"not a folder: {', '.join(missing)}")
    try:
        board = build(runs)
        files = write(board, out)
    except (ValueError, EpisodeLogError) as err:
        fail(str(err))
    except OSError as err:
        fail(f"cannot write to {out}: {err.strerror or err}")
    console.print(markdown(board), markup=False, soft_wrap=True)
    console.print(f"leaderboard in {', '.join(str(f) for f in files)}")


@app.command("export")
def export_cmd(
    run: Path = typer.Argument(..., help="A run folder or a sweep's folder holding task-level trials (lego-pick, lego-place)"),
    format: str = typer.Option("qa", "--format", help="qa: failure question-answer pairs in JSONL (detection, analysis, planning; answers from ground truth) | hf: a datasets.DatasetDict (motion steps, task-level trials; load_from_disk), pip install 'recovlm\\[export]'"),
    out: Path = typer.Option(Path("runs/export"), help="Where the dataset goes, with its dataset card (README.md)"),
) -> None:
    """Export a run's failures as a training dataset with its dataset card."""
    from recovlm.eval.records import EpisodeLogError
    from recovlm.export import FORMATS, export_hf, export_qa

    if format not in FORMATS:
        fail(f"--format must be one of {', '.join(FORMATS)}, not {format!r}")
    if not run.is_dir():
        fail(f"not a folder: {run}")
    try:
        counts = (export_qa if format == "qa" else export_hf)(run, out)
    except (ValueError, FileNotFoundError, EpisodeLogError) as err:
        fail(str(err))
    except OSError as err:
        fail(f"cannot write to {out}: {err.strerror or err}")
    what = (f"{counts['pairs']} question-answer pairs (qa.jsonl, images/)" if format == "qa"
            else f"{counts['motion_rows']} motion steps and {counts['trials']} trials "
                 "(datasets.load_from_disk)")
    console.print(f"{what} from {run} in {out}/, with its dataset card (README.md)")


@app.command("generate")
def generate_cmd(
    out: Path = typer.Option(Path("runs/generate"), help="Where the runs (DIR/runs) and the dataset (DIR/dataset) go"),
    seeds: int = typer.Option(5, help="Trial seeds per failure type and structure set, and motion episodes per task, at each level"),
    variation: str = typer.Option("clean,mild,hard", help="Scene variation levels, comma-separated"),
    motion: bool = typer.Option(True, help="Also motion episodes of every motion task (perturbed starts, the reference controller's recovery)"),
    format: str = typer.Option("hf", "--format", help="The dataset: hf (datasets.DatasetDict) | qa (question-answer pairs)"),
    workers: int = typer.Option(1, help="Simulation worker processes (with --executor ray: actors)"),
    executor: Optional[str] = typer.Option(None, help="local | ray"),
    address: Optional[str] = typer.Option(None, help="With --executor ray: the cluster"),
    resume: bool = typer.Option(False, help="Continue a generation in OUT"),
    seed: int = typer.Option(0, help="The first trial seed and the run seed of the motion episodes"),
) -> None:
    """Mass-produce labelled failures: every failure type at every variation level over N
    seeds (and motion episodes), run by the reference policies, exported as a dataset."""
    from recovlm.eval.options import BenchOptions
    from recovlm.export import FORMATS, export_hf, export_qa
    from recovlm.generate import write_config

    if format not in FORMATS:
        fail(f"--format must be one of {', '.join(FORMATS)}, not {format!r}")
    if workers < 1:
        fail("--workers must be at least 1")
    try:
        config = write_config(out, seeds, split_list(variation) or ["clean"], motion, seed)
    except ValueError as err:
        fail(str(err))
    plan = load_bench_plan(str(config), None, None, None, None)
    executor = check_executor(executor, address)
    opts = BenchOptions(workers=workers, resume=resume, executor=executor, address=address)
    print_sweep_result(run_sweep(plan, out / "runs", opts), out / "runs", "quiet")
    try:
        counts = (export_qa if format == "qa" else export_hf)(out / "runs", out / "dataset")
    except (ValueError, FileNotFoundError) as err:
        fail(str(err))
    console.print(f"dataset in {out / 'dataset'}/ ({counts['trials']} trials"
                  + (f", {counts['motion_rows']} motion steps" if format == "hf" else
                     f", {counts['pairs']} question-answer pairs") + "; README.md is its card)")


@app.command("report")
def report_cmd(
    runs: list[Path] = typer.Argument(..., help="A sweep folder written by `recovlm bench` (or a `run` folder); several: a report of each, and a leaderboard of them all (FIRST/leaderboard/) that each report links"),
    gif_episodes: Optional[int] = typer.Option(None, help="Gallery entries per cell, each worst-first episode with its GIF (default 2; -1: a GIF of every episode)"),
    single_file: bool = typer.Option(False, "--single-file", help="Also write OUT/report_single.html, one self-contained file with its images embedded (downscaled), that can be sent alone"),
) -> None:
    """Write RUN/report.html, RUN/report.md and a page per cell: tables, plots, a
    failures-first gallery and an episode browser."""
    from recovlm.eval.compare import build, write
    from recovlm.eval.records import EpisodeLogError
    from recovlm.eval.report import ReportError, write_report

    board = None
    try:
        if len(runs) > 1:
            missing = [str(r) for r in runs if not r.is_dir()]
            if missing:
                fail(f"not a folder: {', '.join(missing)}")
            board = write(build(runs), runs[0] / "leaderboard")
            console.print(f"leaderboard of {len(runs)} runs: {board[0].parent}/")
        for run in runs:
            html, md = write_report(run, gif_episodes=gif_episodes, single_file=single_file,
                                    leaderboard=board[0].with_suffix(".html") if board else None)
            console.print(f"report: {html} and {md}")
    except (ReportError, EpisodeLogError, ValueError) as err:
        fail(str(err))
