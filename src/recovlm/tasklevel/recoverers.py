"""The task-level recoverers by name, and the factories that build a recoverer, its judge and a
build's monitor from the command line's options (``recovlm run``, ``recovlm bench``, the
Python API). Each recoverer module registers itself here with ``@RECOVERERS.register``; the
CLI glue (:mod:`.cli`) and the task-level kinds of jobs (:mod:`.kind`, :mod:`.build_kind`) build
through these, so nothing below imports the command line.
"""

from __future__ import annotations

from typing import Any, Callable

from recovlm.registry import Registry, UnknownNameError
from recovlm.vlm.options import ModelOptions

PAPER_SEEDS = 5  # seeds per (structure set, failure type) in the paper
DEFAULT_REPLAN_ROUNDS = 2
#: samples per trial conversation: the paper's 15 per type are 3 sets x 5 seeds here, each
#: seed sampled once (the release sampled each of its 3 photo cases 5 times)
DEFAULT_REPEATS = 1
#: the release's sampling for model runs (no temperature sent: the provider's default, 1 for
#: OpenAI; max_tokens 512)
DEFAULT_SAMPLING = "release"


def make_judge(policy: str, judge: str | None = None, model: ModelOptions | None = None):
    """The grader of A: ``judge`` (``rule`` or ``BACKEND:MODEL``), by default the model under
    test (``model.spec``) for a model policy and the offline rule judge for the reference; a
    model judge is reached with ``model``'s transport."""
    from .judge import make_judge as _make

    model = model or ModelOptions()
    return _make(judge, default=model.spec if policy == "vlm" else None, model=model)


class UnknownRecovererError(UnknownNameError, ValueError):
    """A policy that has no task-level recoverer."""


#: task-level recoverers by policy name: constructors taking make_recoverer's options. Each
#: recoverer module of :mod:`recovlm.tasklevel` registers its own with
#: ``@RECOVERERS.register("name")`` (read from its source, imported when the name is used)
RECOVERERS: Registry[Callable[..., Any]] = Registry(
    "task-level recoverer", error=UnknownRecovererError, package="recovlm.tasklevel",
    decorator="RECOVERERS.register")


def make_recoverer(policy: str, strategy: str | None = None,
                   model: ModelOptions | None = None,
                   replan_rounds: int = DEFAULT_REPLAN_ROUNDS, sampling: str | None = None,
                   closed_set: bool = True):
    """A recoverer for ``policy`` (:data:`RECOVERERS`: reference | vlm).

    ``model``: the model and its transport (spec, base URL, cache, timeout, image size,
    retry budget); ``replan_rounds``: verified replanning rounds of the VLM recoverer (0
    disables it); ``sampling``: ``release`` (default: as the release, no temperature,
    max_tokens 512) or ``greedy``; ``closed_set``: the VLM also picks a failure id from the
    list (``analysis_closed``)."""
    return RECOVERERS.get(policy)(strategy=strategy, model=model or ModelOptions(),
                                  replan_rounds=replan_rounds, sampling=sampling,
                                  closed_set=closed_set)
