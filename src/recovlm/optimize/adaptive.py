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

``python -m recovlm.optimize.adaptive OUT`` writes ``OUT/adaptive.json``. Test seeds are run
only here, after the search, and are logged in ``seeds.jsonl`` with phase ``test``. With the
fixture (``literal-limited:``) it is a FIXTURE, as every file of that folder.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from recovlm.perception.color import HSV_RANGES, mask

__all__ = ["scene_features", "NearestCentroid", "adaptive_choice"]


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


def adaptive_choice(out: "str | Path", space: "str | Path | None" = None,
                    log: Callable[[str], None] = print) -> dict[str, Any]:
    """Module docstring, 2-4, on the folder of a finished ``recovlm optimize`` run;
    ``space``: the ``--space`` file that run was given (default: the shipped one)."""
    import optuna

    from recovlm.eval.stats import bootstrap_ci
    from recovlm.optimize.evaluate import BudgetMeter, Evaluator
    from recovlm.optimize.search import open_study
    from recovlm.optimize.space import load_space
    from recovlm.optimize.run import trial_strategy
    from recovlm.plainyaml import load as load_yaml
    from recovlm.policies.vlm_policy import VLMPolicy
    from recovlm.prompting.strategy import get_strategy
    from recovlm.vlm.cache import ResponseCache

    out = Path(out)
    result = json.loads((out / "result.json").read_text(encoding="utf-8"))
    prov = load_yaml((out / "strategy.yaml").read_text(encoding="utf-8"))["provenance"]
    tasks, vlm = dict(prov["tasks"]), prov["vlm"]
    fit_seeds = {"train": list(prov["train_seeds"]), "val": list(prov["val_seeds"])}
    test_seeds = list(result["test"]["seeds"])
    space = load_space(space)
    study = open_study(out, resume=True, seed=0, prune_after=1)
    by_number = {t.number: t for t in study.trials
                 if t.state == optuna.trial.TrialState.COMPLETE}
    winner = get_strategy(str(out / "strategy.yaml"))
    # the single best first (the run's winner, with any evolved text), then the other top-k
    cands = [("winner", winner)]
    for c in result["chosen"]["candidates"]:
        s = trial_strategy(space, by_number[c["trial"]])
        if replace(s, name="x") != replace(winner, name="x"):
            cands.append((f"trial-{c['trial']}", s))
    names = [n for n, _ in cands]
    cache = ResponseCache(out / "cache.sqlite", "use")
    meter = BudgetMeter()

    def scenes(phase: str, seeds: list[int]) -> tuple[list[tuple[str, int]], np.ndarray, np.ndarray]:
        ev = Evaluator(phase, tasks, seeds, vlm, out, meter, cache=cache)
        try:
            keys = [(t, s) for s in seeds for t in tasks]
            feats = []
            for task_id, seed in keys:
                env = ev._env(task_id)
                VLMPolicy(ev.client_for(winner), winner, env)  # the winner's look of the scene
                feats.append(scene_features(env.reset(seed).images))
            scores = np.zeros((len(keys), len(cands)))
            for j, (name, s) in enumerate(cands):
                res = ev.run(s)
                got = {(r.task, r.seed): r.score for r in res}
                scores[:, j] = [got[k] for k in keys]
                log(f"adaptive: {phase}: {name}: mean {scores[:, j].mean():.3f}")
            return keys, np.array(feats), scores
        finally:
            ev.close()

    fit = [scenes(p, seeds) for p, seeds in fit_seeds.items()]
    x = np.vstack([f[1] for f in fit])
    y = np.vstack([f[2] for f in fit])
    labels = label_scenes(y)
    rule = NearestCentroid().fit(x, labels)
    keys, xt, yt = scenes("test", test_seeds)
    picks = rule.predict(xt)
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
        "fixture": vlm.startswith("literal"), "vlm": vlm, "tasks": tasks,
        "strategies": {n: s.to_dict() for n, s in cands},
        "fit_scenes": [list(k) for f in fit for k in f[0]],
        "fit_labels": [names[i] for i in labels],
        "fit_label_counts": {n: labels.count(i) for i, n in enumerate(names)},
        "test_seeds": test_seeds,
        "test": {"single_best": summary(single), "adaptive": summary(adaptive),
                 "oracle": summary(oracle), "difference": {"mean": float(diff.mean()),
                                                           "ci95": [float(lo), float(hi)]},
                 "per_scene": [{"task": k[0], "seed": k[1], "pick": names[p],
                                "scores": dict(zip(names, map(float, row)))}
                               for k, p, row in zip(keys, picks, yt)]},
        "beats_single_best": verdict,
        "calls_sent": meter.calls, "cached": meter.cached,
    }
    (out / "adaptive.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    log(f"adaptive: test: single best {single.mean():.3f}, adaptive {adaptive.mean():.3f}, "
        f"oracle {oracle.mean():.3f}; difference {diff.mean():+.3f} [{lo:+.3f}, {hi:+.3f}]: "
        f"beats the single best: {verdict}")
    return report


if __name__ == "__main__":  # pragma: no cover - python -m recovlm.optimize.adaptive OUT
    if len(sys.argv) not in (2, 3):
        sys.exit("usage: python -m recovlm.optimize.adaptive OUT [SPACE] (a recovlm optimize "
                 "folder, and the --space file it was given)")
    adaptive_choice(sys.argv[1], sys.argv[2] if len(sys.argv) == 3 else None)
