"""The search space of ``recovlm optimize`` as data: ``space.yaml`` in this package, or a file
given with ``--space``. Each knob is a part of :class:`~recovlm.prompting.strategy.Strategy`,
so a point of the space is a strategy, and the result a strategy file every command reads.

Knobs are checked when the file is read: an unknown name is an error that says the closest
known one, and every choice is tried on a real ``Strategy`` so a value the prompt builder
would refuse is refused here, before any trial runs.
"""

from __future__ import annotations

from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from recovlm import plainyaml
from recovlm.prompting.strategy import TEMPLATE_PARTS, Strategy, check_part_names, get_strategy


class Knob(BaseModel):
    """One searched part: ``choices`` (categorical) or ``low``/``high`` (numeric)."""

    model_config = ConfigDict(extra="forbid")

    choices: list[Any] | None = None
    low: float | None = None
    high: float | None = None
    step: float | None = None
    log: bool = False
    int_: bool = Field(False, alias="int")

    @model_validator(mode="after")
    def _one_kind(self) -> "Knob":
        numeric = self.low is not None or self.high is not None
        if (self.choices is None) == (not numeric):
            raise ValueError("give either choices: [...] or low: and high:")
        if numeric and (self.low is None or self.high is None or self.low > self.high):
            raise ValueError("a numeric knob needs low <= high")
        if self.choices is not None and not self.choices:
            raise ValueError("choices is empty")
        return self

    def values_to_check(self) -> list[Any]:
        if self.choices is not None:
            return list(self.choices)
        kind = int if self.int_ else float
        return [kind(self.low), kind(self.high)]


class TextSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    evolve: list[str] = Field(default_factory=list)


class SearchSpace(BaseModel):
    """``start`` (a strategy), ``knobs`` (part -> Knob), ``text.evolve`` (free-text parts)."""

    model_config = ConfigDict(extra="forbid")

    start: str = "full"
    knobs: dict[str, Knob]
    text: TextSpec = Field(default_factory=TextSpec)

    def start_strategy(self) -> Strategy:
        return get_strategy(self.start)

    def check(self, where: str) -> "SearchSpace":
        """Every knob a real part, every choice a value that part accepts."""
        check_part_names(self.knobs, where)
        base = self.start_strategy()
        for name, knob in self.knobs.items():
            if name in TEMPLATE_PARTS:
                raise ValueError(f"{where}: {name!r} is free text; list it under text.evolve")
            for value in knob.values_to_check():
                try:
                    replace(base, **{name: value})
                except (TypeError, ValueError) as err:
                    raise ValueError(f"{where}: knob {name!r}: {err}") from None
        bad = [t for t in self.text.evolve if t not in TEMPLATE_PARTS]
        if bad:
            raise ValueError(f"{where}: text.evolve: {bad[0]!r} is not a free-text part; "
                             f"free-text parts: {', '.join(TEMPLATE_PARTS)}")
        return self

    def suggest(self, trial: Any) -> Strategy:
        """The strategy an Optuna trial proposes (its parameters named as the knobs)."""
        values: dict[str, Any] = {}
        for name, k in self.knobs.items():
            if k.choices is not None:
                values[name] = trial.suggest_categorical(name, k.choices)
            elif k.int_:
                values[name] = trial.suggest_int(name, int(k.low), int(k.high),
                                                 step=int(k.step or 1), log=k.log)
            else:
                values[name] = trial.suggest_float(name, k.low, k.high, step=k.step, log=k.log)
        return replace(self.start_strategy(), name=f"trial-{trial.number}", **values)

    def start_params(self) -> dict[str, Any]:
        """The starting strategy's value of every knob (trial 0 is enqueued with them);
        a value outside a knob's range is left out, for the sampler to choose."""
        base = self.start_strategy()
        out = {}
        for name, k in self.knobs.items():
            v = getattr(base, name)
            if (k.choices is not None and v in k.choices) or (
                    k.choices is None and k.low <= v <= k.high):
                out[name] = v
        return out


def default_space_path() -> Path:
    return Path(str(resources.files("recovlm.optimize") / "space.yaml"))


def load_space(path: "str | Path | None" = None) -> SearchSpace:
    """The search space in ``path`` (default: the shipped ``space.yaml``), checked."""
    path = Path(path) if path else default_space_path()
    if not path.is_file():
        raise ValueError(f"search space file {path} does not exist")
    try:
        data = plainyaml.load(path.read_text(encoding="utf-8"))
        space = SearchSpace.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise ValueError(f"search space {path}: {loc}: {first['msg']}") from None
    except Exception as err:  # YAML syntax
        if isinstance(err, ValueError) and str(err).startswith("search space"):
            raise
        raise ValueError(f"search space {path}: {err}") from None
    return space.check(f"search space {path}")


#: the copy of its search space a run keeps in its folder (``--resume`` and the adaptive
#: step read it, so the space is given once)
RECORDED = "space.yaml"


def _knob_text(knob: dict[str, Any] | None) -> str:
    if knob is None:
        return "absent"
    return ", ".join(f"{k}: {v}" for k, v in knob.items() if v is not None and v is not False)


def space_difference(recorded: SearchSpace, given: SearchSpace) -> str | None:
    """The first difference between two spaces, in words (None: the same space)."""
    a, b = recorded.model_dump(by_alias=True), given.model_dump(by_alias=True)
    if a["start"] != b["start"]:
        return f"start: {a['start']!r} recorded, {b['start']!r} given"
    for name in sorted(set(a["knobs"]) | set(b["knobs"])):
        ka, kb = a["knobs"].get(name), b["knobs"].get(name)
        if ka != kb:
            return f"knob {name}: {_knob_text(ka)} recorded, {_knob_text(kb)} given"
    if a["text"] != b["text"]:
        return f"text.evolve: {a['text']['evolve']} recorded, {b['text']['evolve']} given"
    return None


def worded(space: SearchSpace, wording: str | None) -> SearchSpace:
    """The space with its starting strategy (and so every trial) asked in ``wording``
    (``paper`` | ``recovlm``; ``None``: as the space says)."""
    from recovlm.prompting.strategy import with_wording

    if wording is None:
        return space
    return space.model_copy(update={"start": with_wording(space.start, wording)})


def run_space(out: "str | Path", given: "str | Path | None", *, reuse: bool,
              wording: str | None = None) -> SearchSpace:
    """The search space of the run in ``out``. A new run (``reuse`` false): ``given`` (default:
    the shipped space). A resumed run or a later step on its folder (``reuse``): the copy the
    run recorded, ``out/space.yaml``; a ``given`` space must be the same (else one line naming
    the first difference); a folder with no copy (made before runs recorded one) takes
    ``given`` (default: the shipped space)."""
    recorded = Path(out) / RECORDED
    if not reuse or not recorded.is_file():
        return worded(load_space(given), wording)
    space = load_space(recorded)
    if given is not None:
        diff = space_difference(space, worded(load_space(given), wording))
        if diff:
            raise ValueError(f"--space {given} is not the search space of {out} ({diff}); "
                             f"leave --space out to use the recorded {recorded}")
    return space


def record_space(out: "str | Path", given: "str | Path | None", *, overwrite: bool = False,
                 wording: str | None = None) -> Path:
    """Copy the space file a run was given (default: the shipped one) into its folder: where
    there is none, or (``overwrite``: a new run) over one left by a start that ran no search.
    With ``wording``, the copy's ``start:`` says it (``full+wording=paper``), so a resume and
    ``optimize-adaptive`` read the space the search ran."""
    import re

    path = Path(out) / RECORDED
    if overwrite or not path.is_file():
        src = Path(given) if given else default_space_path()
        text = src.read_text(encoding="utf-8")
        if wording is not None:
            start = worded(load_space(src), wording).start
            line = f"start: {start}  # recovlm optimize --wording {wording}"
            text, n = re.subn(r"(?m)^start:.*$", line, text, count=1)
            text = text if n else f"{line}\n{text}"
        path.write_text(text, encoding="utf-8")
    return path


def trial_strategy(space: SearchSpace, trial: Any) -> Strategy:
    """The strategy an Optuna trial of ``space`` tried: the space's start with the trial's
    parameters, named after the trial."""
    return replace(space.start_strategy(), name=f"trial-{trial.number}", **trial.params)
