"""Fixtures for the task-level tests: a rendered subset of the trials."""

import pytest

from recovlm.skills.failures import FAILURE_IDS, STRUCTURE_SETS
from recovlm.tasklevel.trials import generate_trial


@pytest.fixture(scope="session")
def subset(trials_root):
    """Seed 0 of every failure type (and success) on every structure set: 30 trials."""
    out = []
    for suite, fails in (("lego-pick", FAILURE_IDS[:4]), ("lego-place", FAILURE_IDS[4:])):
        for f in (*fails, "none"):
            for s in STRUCTURE_SETS:
                out.append(generate_trial(suite, s, f, 0, root=trials_root))
    return out
