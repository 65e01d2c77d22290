"""One registry pattern: register, get, list, and an unknown name answered with the closest."""

from __future__ import annotations

import pytest

from recovlm.registry import Registry, UnknownNameError

SLOW: Registry[int] = Registry("widget")  # replaced by the thread test


def test_register_get_list_and_did_you_mean():
    reg: Registry[int] = Registry("widget")
    reg.register("alpha", 1)

    @reg.register("beta")
    def beta() -> int:
        return 2

    assert reg.names() == ["alpha", "beta"] and "alpha" in reg and "gamma" not in reg
    assert reg.get("alpha") == 1 and reg.get("beta") is beta
    with pytest.raises(UnknownNameError) as err:
        reg.get("alpah")
    assert str(err.value) == "unknown widget 'alpah'; did you mean 'alpha'? known: alpha, beta"
    with pytest.raises(UnknownNameError, match=r"unknown widget 'zzz'; known: alpha, beta"):
        reg.get("zzz")
    with pytest.raises(ValueError, match="registered twice"):
        reg.register("alpha", 3)


@pytest.mark.parametrize("lookup, wrong, right", [
    ("recovlm.tasks.registry:get_task_class", "target-rech", "target-reach"),
    ("recovlm.policies.factory:make_policy", "refrence", "reference"),
    ("recovlm.vlm.factory:parse_spec", "opnai:gpt-4o", "openai"),
])
def test_every_registry_suggests_the_closest_name(lookup, wrong, right):
    import importlib

    module, name = lookup.split(":")
    with pytest.raises((KeyError, ValueError)) as err:
        getattr(importlib.import_module(module), name)(wrong)
    assert f"did you mean '{right}'" in str(err.value)


def test_the_kinds_list_what_the_project_ships():
    from recovlm.policies.factory import POLICIES
    from recovlm.tasks.registry import TASKS
    from recovlm.vlm.factory import BACKENDS

    assert set(TASKS.names()) == {"target-reach", "target-reach-wide", "rotation", "rotation-wrist",
                                  "lego-assembly", "grasp-1d", "grasp-2d", "grasp-3d",
                                  "grasp-1d-tape", "grasp-2d-tape", "grasp-3d-tape"}
    assert POLICIES.names() == ["openpi", "openvla", "pivot", "reference", "scripted", "vlm"]
    assert BACKENDS.names() == ["anthropic", "hf", "literal", "literal-limited", "openai"]


def test_strategies_and_recoverers_answer_unknown_names_the_same_way():
    from recovlm.prompting.strategy import get_strategy
    from recovlm.tasklevel.cli import RECOVERERS, make_recoverer

    with pytest.raises(ValueError, match="did you mean 'full'"):
        get_strategy("ful")
    assert RECOVERERS.names() == ["reference", "vlm"]
    with pytest.raises(ValueError, match="unknown task-level recoverer 'vlmm'; did you mean 'vlm'"):
        make_recoverer("vlmm")


def test_threads_never_see_a_half_loaded_registry(tmp_path, monkeypatch):
    """Episode threads look tasks up at once: each must find every registered name."""
    import sys
    import threading
    import time

    module = tmp_path / "slow_widgets.py"
    module.write_text("import time\nfrom tests.test_registry import SLOW\n"
                      "time.sleep(0.2)\nSLOW.register('w', 1)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    global SLOW
    SLOW = Registry("widget", ("slow_widgets",))
    got: list[object] = []

    def look() -> None:
        try:
            got.append(SLOW.get("w"))
        except UnknownNameError as err:
            got.append(err)

    threads = [threading.Thread(target=look) for _ in range(4)]
    for t in threads:
        t.start()
        time.sleep(0.01)
    for t in threads:
        t.join()
    sys.modules.pop("slow_widgets", None)
    assert got == [1, 1, 1, 1]
