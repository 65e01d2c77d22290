"""A registry looked up by many threads at once (a threaded Ray actor's episode threads, a
worker's threads) loads its modules once, and no thread sees it half-loaded."""

from __future__ import annotations

import sys
import threading
import types

from recovlm.registry import Registry


def test_threads_wait_for_the_modules_of_a_registry(monkeypatch):
    reg: Registry = Registry("thing", ("fake_slow_things",))
    loaded = []
    started = threading.Event()

    class SlowModule(types.ModuleType):
        pass

    def slow_import(name, *a, **k):
        started.set()
        loaded.append(name)
        threading.Event().wait(0.2)  # a module that takes a while to import
        reg.register("a", 1)
        assert reg.names() == ["a"]  # the loading thread may look names up as it loads
        return SlowModule(name)

    monkeypatch.setattr("importlib.import_module", slow_import)
    got, errors = [], []

    def look() -> None:
        try:
            got.append(reg.get("a"))
        except Exception as err:  # noqa: BLE001 (the failure this test is about)
            errors.append(err)

    threads = [threading.Thread(target=look) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and got == [1] * 6 and loaded == ["fake_slow_things"]
    assert "fake_slow_things" not in sys.modules
