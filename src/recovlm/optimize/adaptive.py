"""Instance-adaptive choice: a prompt per scene, picked from cheap features of its first frame.

After ``recovlm optimize`` (its folder ``OUT``), the top-k trials that were scored on the val
seeds (``result.json``'s ``chosen.candidates``) are kept, and a rule learns which of them to
ask on a scene:

1. **Features** of a scene (:func:`scene_features`): statistics of the pixels of its first
   frame, as the single best strategy renders it, before any step: per camera the mean R, G,
   B, the grey level's spread, and for each of the reference perception's colours (red,
   green, blue, yellow) the share of the frame it covers and the centre of those pixels
   (0-1 across and down). No simulator state.
2. **Labels**: on every train and val scene each of the k is run (the run's cache answers
   the repeated requests); a scene's label is the one that scored best on it, the single best
   on a tie (so a rule that learns nothing picks the single best).
3. **The rule** (:class:`NearestCentroid`): features standardised on those scenes, one
   centroid per strategy that won a scene; a new scene gets the strategy of the nearest
   centroid.
4. **The test**: on the test seeds (clean scenes) every one of the k is run; the adaptive
   score of a scene is the score of the one the rule picked, compared with the single best
   (the run's winner) seed by seed: the mean paired difference with a bootstrap 95% CI, and
   the oracle (the best of the k on each scene, which no rule can beat).

Two ways in, one code path (:class:`AdaptiveChoice`): ``recovlm optimize ... --adaptive K``
runs it in the same command (the rule learnt on the train and val scenes before any test seed
is run, tested after the held-out test), and ``recovlm optimize-adaptive OUT`` runs it on a
finished folder (:func:`adaptive_choice`). Either counts its calls in the run's budget meter
(``budget.json``; learning the rule stops at the budget, its test does not, as the held-out
test), logs its episodes in ``seeds.jsonl`` with their phase, writes ``OUT/adaptive.json`` and
puts the result in ``result.json`` and the report. The search space is the copy the run
recorded (``OUT/space.yaml``). With the fixture (``literal-limited:``) it is a FIXTURE, as
every file of that folder.
"""

from __future__ import annotations

import logging
import json
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from recovlm.optimize.evaluate import BudgetExhausted, BudgetMeter
from recovlm.perception.color import HSV_RANGES, mask

_log = logging.getLogger(__name__)

__all__ = ["scene_features", "NearestCentroid", "AdaptiveChoice", "adaptive_choice",
           "BudgetExhausted"]


def scene_features(images: dict[str, np.ndarray]) -> np.ndarray:
    """The cheap features of a scene's first frame (module docstring, 1), cameras in name order."""
    out: list[float] = []
    for cam in sorted(images):
        img = np.ascontiguousarray(images[cam][:, :, :3])
        h, w = img.shape[:2]
        out += [float(v) / 255 for v in img.reshape(-1, 3).mean(axis=0)]
        out.append(float(img.mean(axis=2).std()) / 255)
        for colour in HSV_RANGES:
            m = mask(img, colour)
            share = float(m.mean())
            ys, xs = np.nonzero(m)
            cu, cv = (float(xs.mean()) / w, float(ys.mean()) / h) if len(xs) else (0.5, 0.5)
            out += [share, cu, cv]
    return np.array(out)


class NearestCentroid:
    """Standardised features, one centroid per label seen; the nearest centroid's label."""

    def fit(self, x: np.ndarray, labels: list[int]) -> "NearestCentroid":
        x = np.asarray(x, float)
        self.mean = x.mean(axis=0)
        std = x.std(axis=0)
        self.std = np.where(std > 1e-9, std, 1.0)
        z = (x - self.mean) / self.std
        self.labels = sorted(set(labels))
        self.centroids = np.array([z[[i for i, l in enumerate(labels) if l == lab]].mean(axis=0)
                                   for lab in self.labels])
        return self

    def predict(self, x: np.ndarray) -> list[int]:
        z = (np.atleast_2d(np.asarray(x, float)) - self.mean) / self.std
        d = ((z[:, None, :] - self.centroids[None, :, :]) ** 2).sum(axis=2)
        return [self.labels[int(i)] for i in d.argmin(axis=1)]


def label_scenes(scores: np.ndarray) -> list[int]:
    """Per scene (row), the strategy (column) that scored best; column 0 (the single best)
    on a tie, then the lower column."""
    out = []
    for row in np.asarray(scores, float):
        best = row.max()
        out.append(0 if row[0] >= best - 1e-12 else int(np.flatnonzero(row >= best - 1e-12)[0]))
    return out


def pick_candidates(space: Any, out: Path, result: dict[str, Any], k: int | None
                    ) -> list[tuple[str, Any]]:
    """The winner (``strategy.yaml``: the single best, with any evolved text) first, then the
    ``k`` best of the trials scored on the val seeds (all of them: ``k`` None), by val score,
    less any that is the winner."""
    import optuna

    from recovlm.optimize.space import trial_strategy
    from recovlm.optimize.search import open_study
    from recovlm.prompting.strategy import get_strategy

    try:
        study = open_study(out, resume=True, seed=0, prune_after=1)
        by_number = {t.number: t for t in study.trials
                     if t.state == optuna.trial.TrialState.COMPLETE}
    except Exception as err:  # noqa: BLE001 - SQLAlchemy's and Optuna's many errors
        raise ValueError(f"{out / 'study.db'} cannot be read as the run's Optuna study "
                         f"({type(err).__name__}: {str(err).splitlines()[0][:100]})") from None
    winner = get_strategy(str(out / "strategy.yaml"))
    rows = sorted(result["chosen"]["candidates"], key=lambda c: -c["val"])
    cands = [("winner", winner)]
    for c in rows[:k]:
        if c["trial"] not in by_number:
            raise ValueError(f"{out / 'result.json'} names trial {c['trial']}, which "
                             f"{out / 'study.db'} has not finished")
        s = trial_strategy(space, by_number[c["trial"]])
        if replace(s, name="x") != replace(winner, name="x"):
            cands.append((f"trial-{c['trial']}", s))
    return cands


class AdaptiveChoice:
    """The module docstring's steps 2-4 for a run folder: :meth:`fit` on the train and val
    scenes, then :meth:`test` on the test seeds."""

    def __init__(self, out: Path, tasks: dict[str, float], vlm: str,
                 fit_seeds: dict[str, list[int]], test_seeds: list[int],
                 cands: list[tuple[str, Any]], cache: Any, meter: BudgetMeter, *,
                 base_url: str | None = None, log: Callable[[str], None] | None = None) -> None:
        log = log or _log.info
        self.out, self.tasks, self.vlm, self.base_url = Path(out), dict(tasks), vlm, base_url
        self.fit_seeds, self.test_seeds = fit_seeds, list(test_seeds)
        self.cands, self.names = cands, [n for n, _ in cands]
        self.cache, self.meter, self.log = cache, meter, log

    @classmethod
    def for_run(cls, out: "str | Path", space: Any, result: dict[str, Any], k: int | None,
                test_seeds: list[int], cache: Any, meter: BudgetMeter, *,
                base_url: str | None = None, log: Callable[[str], None] | None = None
                ) -> "AdaptiveChoice":
        """The run in ``out`` (its ``strategy.yaml`` provenance: tasks, model, seeds)."""
        log = log or _log.info
        from recovlm.plainyaml import load as load_yaml

        out = Path(out)
        path = out / "strategy.yaml"
        try:
            prov = load_yaml(path.read_text(encoding="utf-8"))["provenance"]
            tasks, vlm = dict(prov["tasks"]), prov["vlm"]
            fit = {"train": [int(x) for x in prov["train_seeds"]],
                   "val": [int(x) for x in prov["val_seeds"]]}
            if not isinstance(vlm, str) or not all(isinstance(t, str) for t in tasks):
                raise TypeError("tasks and vlm must be names")
        except Exception as err:  # noqa: BLE001 - unreadable, not YAML, or not its shape
            raise ValueError(f"{path} has no readable provenance (tasks, vlm, train_seeds, "
                             f"val_seeds) as `recovlm optimize` writes it ({type(err).__name__}: "
                             f"{str(err)[:80]})") from None
        return cls(out, tasks, vlm, fit, test_seeds, pick_candidates(space, out, result, k),
                   cache, meter, base_url=base_url, log=log)

    def _scenes(self, phase: str, seeds: list[int], meter: BudgetMeter
                ) -> tuple[list[tuple[str, int]], np.ndarray, np.ndarray]:
        from recovlm.optimize.evaluate import Evaluator
        from recovlm.policies.vlm_policy import VLMPolicy

        winner = self.cands[0][1]
        ev = Evaluator(phase, self.tasks, seeds, self.vlm, self.out, meter, cache=self.cache,
                       base_url=self.base_url)
        try:
            keys = [(t, s) for s in seeds for t in self.tasks]
            feats = []
            for task_id, seed in keys:
                env = ev._env(task_id)
                VLMPolicy(ev.client_for(winner), winner, env)  # the winner's look of the scene
                feats.append(scene_features(env.reset(seed).images))
            scores = np.zeros((len(keys), len(self.cands)))
            for j, (name, s) in enumerate(self.cands):
                got = {(r.task, r.seed): r.score for r in ev.run(s)}
                scores[:, j] = [got[k] for k in keys]
                self.log(f"adaptive: {phase}: {name}: mean {scores[:, j].mean():.3f}")
            return keys, np.array(feats), scores
        finally:
            ev.close()

    def fit(self) -> "AdaptiveChoice":
        """Labels on the train and val scenes and the rule; stops at the run's budget
        (:class:`BudgetExhausted`)."""
        calls0, cached0 = self.meter.calls, self.meter.cached
        self.fit_data = [self._scenes(p, seeds, self.meter) for p, seeds in self.fit_seeds.items()]
        self.fit_calls = (self.meter.calls - calls0, self.meter.cached - cached0)
        x = np.vstack([f[1] for f in self.fit_data])
        self.labels = label_scenes(np.vstack([f[2] for f in self.fit_data]))
        self.rule = NearestCentroid().fit(x, self.labels)
        return self

    def test(self) -> dict[str, Any]:
        """Every candidate on the test seeds (clean scenes; not cut short by the budget, but
        counted in it); writes ``adaptive.json`` and returns what it holds."""
        from recovlm.eval.stats import bootstrap_ci

        test_meter = BudgetMeter()
        keys, xt, yt = self._scenes("test", self.test_seeds, test_meter)
        self.meter.calls += test_meter.calls
        self.meter.usd += test_meter.usd
        self.meter.cached += test_meter.cached
        names, labels = self.names, self.labels
        picks = self.rule.predict(xt)
        adaptive = yt[np.arange(len(keys)), picks]
        single, oracle = yt[:, 0], yt.max(axis=1)
        diff = adaptive - single
        lo, hi = bootstrap_ci(list(diff))
        verdict = ("yes" if lo > 0 else "no" if diff.mean() <= 0 else
                   "not shown (the CI of the difference includes 0)")

        def summary(v: np.ndarray) -> dict[str, Any]:
            a, b = bootstrap_ci(list(v))
            return {"mean": float(v.mean()), "ci95": [float(a), float(b)]}

        report = {
            "fixture": self.vlm.startswith("literal"), "vlm": self.vlm, "tasks": self.tasks,
            "strategies": {n: s.to_dict() for n, s in self.cands},
            "fit_scenes": [list(k) for f in self.fit_data for k in f[0]],
            "fit_labels": [names[i] for i in labels],
            "fit_label_counts": {n: labels.count(i) for i, n in enumerate(names)},
            "test_seeds": self.test_seeds,
            "test": {"single_best": summary(single), "adaptive": summary(adaptive),
                     "oracle": summary(oracle), "difference": {"mean": float(diff.mean()),
                                                               "ci95": [float(lo), float(hi)]},
                     "per_scene": [{"task": k[0], "seed": k[1], "pick": names[p],
                                    "scores": dict(zip(names, map(float, row)))}
                                   for k, p, row in zip(keys, picks, yt)]},
            "beats_single_best": verdict,
            "calls_sent": self.fit_calls[0] + test_meter.calls,
            "cached": self.fit_calls[1] + test_meter.cached,
        }
        (self.out / "adaptive.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
        self.log(f"adaptive: test: single best {single.mean():.3f}, adaptive "
                 f"{adaptive.mean():.3f}, oracle {oracle.mean():.3f}; difference "
                 f"{diff.mean():+.3f} [{lo:+.3f}, {hi:+.3f}]: beats the single best: {verdict}")
        return report


def _read_result(path: Path) -> dict[str, Any]:
    """A finished run's ``result.json``, checked for what this step reads (the val-scored
    candidates, the test seeds), or one :class:`ValueError` line."""
    try:
        result = json.loads(path.read_text(encoding="utf-8"))
        cands = result["chosen"]["candidates"]
        ok = isinstance(cands, list) and all(
            isinstance(c, dict) and isinstance(c.get("trial"), int)
            and isinstance(c.get("val"), (int, float)) for c in cands)
        seeds = [int(x) for x in result["test"]["seeds"]]
        if not ok or not seeds:
            raise TypeError("candidates or test seeds malformed")
    except Exception as err:  # noqa: BLE001 - unreadable, not JSON, or not its shape
        raise ValueError(f"{path} is not the result.json `recovlm optimize` writes "
                         f"({type(err).__name__}: {str(err)[:80]}); run the search again "
                         "into another --out") from None
    return result


def adaptive_choice(out: "str | Path", k: int | None = None, space: "str | Path | None" = None,
                    *, base_url: str | None = None, budget_calls: int | None = None,
                    budget_usd: float | None = None, log: Callable[[str], None] | None = None
                    ) -> dict[str, Any]:
    """``recovlm optimize-adaptive OUT``: the adaptive choice on a finished run's folder, with
    the space it recorded (``space``: only for a folder made before runs recorded it, or to
    check it is the same). The budgets count what the run spent (``budget.json``); the result
    goes into ``adaptive.json``, ``result.json`` and the report."""
    log = log or _log.info
    from recovlm.optimize.space import RECORDED, record_space, run_space
    from recovlm.optimize.report import write_report
    from recovlm.vlm.cache import ResponseCache

    out = Path(out)
    if not (out / "result.json").is_file():
        raise ValueError(f"{out} has no result.json: run `recovlm optimize` to the end first")
    if space is None and not (out / RECORDED).is_file():
        raise ValueError(f"{out / RECORDED} is missing (a run made before the search space was "
                         "recorded): pass --space FILE, the space that run was given")
    result = _read_result(out / "result.json")
    n = len(result["chosen"]["candidates"])
    if k is not None and not 1 <= k <= n:
        raise ValueError(f"--candidates must be between 1 and the {n} trials the run scored "
                         f"on the val seeds, got {k}")
    space_ = run_space(out, space, reuse=True)
    record_space(out, space)
    meter = BudgetMeter(budget_calls, budget_usd)
    if (out / "budget.json").is_file():
        try:
            spent = json.loads((out / "budget.json").read_text(encoding="utf-8"))
            meter.calls, meter.usd = int(spent["calls"]), float(spent["usd"])
            meter.cached = int(spent.get("cached", 0))
        except Exception as err:  # noqa: BLE001
            raise ValueError(f"{out / 'budget.json'} cannot be read ({type(err).__name__}); "
                             "it says what the run spent, so no budget can be kept") from None
    cache = ResponseCache(out / "cache.sqlite", "use")
    choice = AdaptiveChoice.for_run(out, space_, result, k, list(result["test"]["seeds"]),
                                    cache, meter, base_url=base_url, log=log)
    try:
        choice.fit()
    finally:
        (out / "budget.json").write_text(json.dumps(meter.state()), encoding="utf-8")
    report = choice.test()
    (out / "budget.json").write_text(json.dumps(meter.state()), encoding="utf-8")
    result["adaptive"] = report
    (out / "result.json").write_text(json.dumps(result, indent=1, default=str), encoding="utf-8")
    report["report"] = str(write_report(out, result, log))
    return report
