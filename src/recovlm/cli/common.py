"""What every command shares: the Typer app, the consoles, one-line errors and the checks of
the options several commands take (counts, URLs, wording, variation, model options).
"""

from __future__ import annotations

from pathlib import Path
from typing import NoReturn, Optional

import typer
from rich.console import Console

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Robot failure detection and recovery with vision-language models.")


console = Console()


err_console = Console(stderr=True, soft_wrap=True)  # errors stay greppable, one line


#: the most episodes (or trial seeds) one command accepts: a typo like --episodes 10000000
#: is refused at once instead of planning a run that never ends
MAX_EPISODES = 100_000


def fail(message: str, code: int = 2) -> NoReturn:
    from rich.markup import escape  # a message with [values] must print them, not eat them

    err_console.print(f"[bold red]error:[/] {escape(str(message))}")
    raise typer.Exit(code)


def check_counts(episodes: Optional[int], seed: int) -> None:
    """``--episodes`` and ``--seed`` of run: one clear line for values that cannot work."""
    if seed < 0:
        fail(f"--seed must be 0 or more, got {seed}")
    if episodes is not None and episodes > MAX_EPISODES:
        fail(f"--episodes must be at most {MAX_EPISODES}, got {episodes}")


def check_base_url(url: Optional[str], option: str = "--base-url") -> None:
    from recovlm.vlm.urls import URLError, check_url

    if url is not None:
        try:
            check_url(url, option)
        except URLError as err:
            fail(str(err))


WORDING_HELP = ("Whose words ask the model: recovlm (default: sizes, the step, what each "
                "action does, an 'aligned' option; JSON answers) | paper (the paper's code "
                "release's prompts and answer parsing, two directions per axis)")


def worded(strategy: Optional[str], wording: Optional[str], default: str = "full",
           policy: str = "vlm") -> Optional[str]:
    """``strategy`` asked in ``wording`` (``full`` -> ``full+wording=paper``); one line for a
    bad value, or for a policy that is not asked in words."""
    from recovlm.prompting.strategy import with_wording

    if wording is None:
        return strategy
    if policy != "vlm":
        fail(f"--wording is how a model is asked: it needs --policy vlm, not {policy}")
    try:
        return with_wording(strategy or default, wording)
    except ValueError as err:
        fail(str(err))


RETRY_BUDGET_HELP = ("Seconds one model/OpenVLA request may spend retrying transient errors "
                     "(429, 5xx, timeouts) before the run stops as an outage (default 300)")


def check_variation(level: str) -> str:
    from recovlm.sim.variation import check_level

    try:
        return check_level(level)
    except ValueError as err:
        fail(f"--variation: {err}")


def model_options(**fields):
    """The model flags as one checked :class:`~recovlm.vlm.options.ModelOptions`: a bad value
    is one line here, before any task, client or robot is built."""
    from recovlm.vlm.options import ModelOptions

    try:
        return ModelOptions.build(**fields)
    except ValueError as err:
        fail(str(err))


def split_list(text: Optional[str]) -> Optional[list[str]]:
    return [t.strip() for t in text.split(",") if t.strip()] if text else None


def parse_ints(text: Optional[str], flag: str) -> Optional[list[int]]:
    """A comma-separated list of whole numbers, or one line saying what is wrong."""
    items = split_list(text)
    if items is None:
        return None
    try:
        return [int(t) for t in items]
    except ValueError:
        fail(f"{flag} takes whole numbers separated by commas (e.g. 0,1,2), not {text!r}")


def open_tracker(kind: Optional[str], out: Path, name: str, config: dict):
    """The ``--log`` tracker (None without one); a missing package or a refused run is one
    line."""
    from recovlm.eval.tracking import make_tracker

    try:
        return make_tracker(kind, Path(out), name, config)
    except ValueError as err:
        fail(str(err))


def show_library_log() -> None:
    """The library logs with :mod:`logging` (``recovlm.*``) and prints nothing; the command
    shows its INFO lines on stderr, one plain line each (a user of the library configures
    logging as they like)."""
    import logging
    import sys

    log = logging.getLogger("recovlm")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False


def main() -> None:
    """Console entry point: problems with the machine's set-up are one clear line, not a
    traceback, wherever in a command they surface."""
    from recovlm.assets import AssetsMissingError
    from recovlm.sim.gl import RenderingUnavailableError

    show_library_log()
    try:
        app()
    except (AssetsMissingError, RenderingUnavailableError) as err:
        err_console.print(f"[bold red]error:[/] {err}")
        raise SystemExit(2) from None
