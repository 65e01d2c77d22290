"""Fixtures for the sweep tests: a private task-level trial cache for the session."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session")
def lego_trials(tmp_path_factory):
    """``RECOVLM_TRIALS_DIR`` for in-process and subprocess runs: rendered trials are shared
    between the tests that use the same ones, and never land in the user's cache."""
    root = tmp_path_factory.mktemp("eval_trials")
    old = os.environ.get("RECOVLM_TRIALS_DIR")
    os.environ["RECOVLM_TRIALS_DIR"] = str(root)
    yield root
    if old is None:
        os.environ.pop("RECOVLM_TRIALS_DIR", None)
    else:
        os.environ["RECOVLM_TRIALS_DIR"] = old
