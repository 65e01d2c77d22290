import pytest

import recovlm  # noqa: F401  (chooses the GL backend before mujoco loads)
from recovlm.eval.runner import episode_seeds, run_episode
from recovlm.policies.reference import ReferencePolicy


def run_reference(task, n: int = 10, seed: int = 0) -> list[dict]:
    """The reference controller on the CLI's default seeds (run seed 0)."""
    return [run_episode(task, ReferencePolicy(), s) for s in episode_seeds(seed, n)]


@pytest.fixture
def reference_runner():
    return run_reference
