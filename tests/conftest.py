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


# Scheduling under pytest-xdist (``--dist loadgroup``, see pyproject.toml): every test is its
# own unit of work, so the workers stay busy to the end instead of one of them running a long
# module alone, except
# - every test that starts Ray (the Ray modules, whole): one group, so that two Ray clusters
#   never start at once on two cores (they would starve each other; the two-node one binds
#   ports);
# - the tests that share a costly module-scoped fixture, which stay on one worker so that it
#   is built once.
RAY_MODULES = ("tests/eval/test_ray_executor.py", "tests/eval/test_ray_cluster.py")
COSTLY_MODULE_FIXTURES = (
    "tests/eval/test_bench.py",  # an uninterrupted sweep
    "tests/eval/test_report.py",  # a sweep to report on
    "tests/optimize/test_optimize_cli.py",  # a search
    "tests/vlm/test_hf_backend.py",  # a tiny model, built and saved
)


def pytest_configure(config):
    config.addinivalue_line("markers", "xdist_group(name): run on the worker of its group")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.nodeid.split("::", 1)[0]
        if module in RAY_MODULES:
            item.add_marker(pytest.mark.xdist_group("ray"))
            continue
        for defs in item._fixtureinfo.name2fixturedefs.values():
            fixture = defs[-1]
            if fixture.scope == "module" and fixture.baseid in COSTLY_MODULE_FIXTURES:
                item.add_marker(pytest.mark.xdist_group(fixture.baseid))
                break
