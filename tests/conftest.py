pytest_plugins = ["tests.conftest_servers"]


import os  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def trials_root(tmp_path_factory):
    """A private task-level trial cache for the session, shared by every test folder (and by
    CLI subprocesses through ``RECOVLM_TRIALS_DIR``): trials render once, never into the
    user's cache. Under pytest-xdist the workers share one (the base folder all workers'
    temporary folders sit in): a trial renders under a lock and the others read it."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = tmp_path_factory.getbasetemp().parent / "trials"
        root.mkdir(exist_ok=True)
    else:
        root = tmp_path_factory.mktemp("trials")
    old = os.environ.get("RECOVLM_TRIALS_DIR")
    os.environ["RECOVLM_TRIALS_DIR"] = str(root)
    yield root
    if old is None:
        os.environ.pop("RECOVLM_TRIALS_DIR", None)
    else:
        os.environ["RECOVLM_TRIALS_DIR"] = old
