"""The seeds of a run's episodes, derived from its run seed.

Every layer needs them (the harness runs the episodes, ``recovlm prompts`` and the dry run
show an episode's first queries, the estimate counts requests), so they live below all of
them: stable, distinct, and the first N the same whatever N is.
"""

from __future__ import annotations

import numpy as np


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Per-episode seeds derived from the run seed: stable, distinct, independent of N."""
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(max(episodes, 1))][:episodes]
