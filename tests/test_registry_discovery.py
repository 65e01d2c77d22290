"""A new backend, policy, recoverer, task or feature is one module that registers itself: the
registry reads the modules of its package for the decorator, lists the names without importing
them, and imports a module only when its name is used."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from recovlm.registry import Registry, UnknownNameError, declarations

HEAVY = ("openai", "anthropic", "transformers", "torch")


def _python(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_declarations_are_read_from_the_source():
    source = textwrap.dedent('''
        """A docstring may say @THINGS.register("no") mid-line: it is not a declaration."""
        @THINGS.register("a", model_optional=True)
        def a(): ...

        @THINGS.register(
            "b", "c")  # two names, a call over two lines
        class B: ...

        @THINGS.register("d", key=some_variable)
        def d(): ...
    ''')
    assert declarations(source, "THINGS.register") == [
        ("a", {"model_optional": True}), ("b", {}), ("c", {}), ("d", None)]
    assert declarations("@register_task\nclass T: ...\n", "register_task") is None  # import it


@pytest.fixture
def widgets(tmp_path, monkeypatch):
    """A test-only package ``widgets_pkg``: its registry in __init__, one module per widget,
    one of them importing a stand-in for a heavy SDK."""
    pkg = tmp_path / "widgets_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        "from recovlm.registry import Registry\n"
        "WIDGETS = Registry('widget', package='widgets_pkg', decorator='WIDGETS.register')\n")
    (tmp_path / "heavy_sdk.py").write_text("IMPORTED = True\n")
    (pkg / "gear.py").write_text(
        "import heavy_sdk\nfrom widgets_pkg import WIDGETS\n\n"
        "@WIDGETS.register('gear', teeth=12)\ndef build():\n    return 'a gear'\n")
    (pkg / "notes.py").write_text("X = 1  # no widget here\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield pkg
    for name in [m for m in sys.modules if m.startswith(("widgets_pkg", "heavy_sdk"))]:
        del sys.modules[name]


def test_a_module_dropped_into_the_package_is_found_without_editing_another_file(widgets):
    import widgets_pkg

    (widgets / "spring.py").write_text(  # dropped in: nothing else is edited
        "from widgets_pkg import WIDGETS\n\n"
        "@WIDGETS.register('spring')\ndef build():\n    return 'a spring'\n")
    reg = widgets_pkg.WIDGETS
    assert reg.names() == ["gear", "spring"] and "gear" in reg
    assert reg.info("gear") == {"teeth": 12}
    assert "heavy_sdk" not in sys.modules and "widgets_pkg.gear" not in sys.modules
    assert reg.get("spring")() == "a spring"
    assert "widgets_pkg.spring" in sys.modules and "heavy_sdk" not in sys.modules
    assert reg.get("gear")() == "a gear" and "heavy_sdk" in sys.modules
    with pytest.raises(UnknownNameError, match="unknown widget 'sprin'; did you mean 'spring'"):
        reg.get("sprin")


def test_a_declared_name_that_its_module_does_not_register_is_a_clear_error(widgets):
    (widgets / "liar.py").write_text("# see @WIDGETS.register('ghost'): a mention, not a "
                                     "declaration (not at a line's start)\n")
    (widgets / "broken.py").write_text("from widgets_pkg import WIDGETS\n"
                                       "if False:\n    @WIDGETS.register('ghost')\n"
                                       "    def f(): ...\n")
    import widgets_pkg

    assert widgets_pkg.WIDGETS.names() == ["gear", "ghost"]
    with pytest.raises(ImportError, match="widgets_pkg.broken declares widget 'ghost'"):
        widgets_pkg.WIDGETS.get("ghost")


def test_a_plain_registry_keeps_registration_order():
    reg: Registry[int] = Registry("widget")
    reg.register("zeta", 1)
    reg.register("alpha", 2)
    assert reg.names() == ["zeta", "alpha"]


def test_new_backend_and_policy_modules_are_found_in_the_real_packages(tmp_path):
    """A backend and a policy dropped into (a folder on the path of) recovlm.vlm and
    recovlm.policies: listed, specs checked and unknown names answered without importing
    them; made when used."""
    (tmp_path / "echo_backend.py").write_text(textwrap.dedent('''
        from recovlm.vlm.factory import BACKENDS
        from recovlm.vlm.scripted import ScriptedClient

        @BACKENDS.register("echo", model_optional=True)
        def build(model, base_url, options):
            return ScriptedClient(["echo"])
    '''))
    (tmp_path / "wave_policy.py").write_text(textwrap.dedent('''
        from recovlm.policies.factory import POLICIES

        class Wave:
            id = "wave"

        @POLICIES.register("wave")
        def build(task=None, model=None, amplitude: float = 1.0):
            return Wave()
    '''))
    got = _python(f'''
        import json, sys
        import recovlm.vlm, recovlm.policies
        recovlm.vlm.__path__.append({str(tmp_path)!r})
        recovlm.policies.__path__.append({str(tmp_path)!r})
        from recovlm.vlm.factory import BACKENDS, make_client, parse_spec
        from recovlm.policies.factory import POLICIES, make_policy
        out = {{"backends": BACKENDS.names(), "policies": POLICIES.names(),
               "spec": parse_spec("echo:"),
               "loaded": sorted(m for m in sys.modules
                                if m.endswith(("echo_backend", "wave_policy")))}}
        try:
            parse_spec("ecko:x")
        except ValueError as err:
            out["unknown"] = str(err)
        out["client"] = type(make_client("echo:")).__name__
        out["policy"] = type(make_policy("wave", amplitude=2.0, vlm=None)).__name__
        print(json.dumps(out))
    ''')
    assert "echo" in got["backends"] and "wave" in got["policies"]
    assert got["spec"] == ["echo", ""] and got["loaded"] == []
    assert "did you mean 'echo'" in got["unknown"]
    assert got["client"] == "ScriptedClient" and got["policy"] == "Wave"


def test_importing_recovlm_and_listing_names_imports_no_sdk():
    got = _python(f'''
        import json, sys
        import recovlm
        from recovlm.vlm.factory import BACKENDS, parse_spec
        from recovlm.policies.factory import POLICIES
        from recovlm.tasklevel.cli import RECOVERERS
        from recovlm.perception.servo import FEATURES
        names = [BACKENDS.names(), POLICIES.names(), RECOVERERS.names(), FEATURES.names()]
        parse_spec("openai:gpt-4o"); parse_spec("literal:"); "hf" in BACKENDS
        try:
            parse_spec("antropic:claude")
        except ValueError:
            pass
        print(json.dumps({{"names": names,
                          "heavy": [m for m in {HEAVY!r} if m in sys.modules],
                          "modules": sorted(m for m in sys.modules if m.startswith((
                              "recovlm.vlm.openai_backend", "recovlm.vlm.anthropic_backend",
                              "recovlm.vlm.hf_backend", "recovlm.vlm.literal",
                              "recovlm.policies.vlm_policy", "recovlm.tasklevel.vlm_recoverer",
                              "recovlm.tasks.grasp")))}}))
    ''')
    assert got["heavy"] == [] and got["modules"] == []
    assert got["names"][0] == ["anthropic", "hf", "literal", "literal-limited", "openai"]
    assert got["names"][1] == ["openpi", "openvla", "pivot", "reference", "scripted", "vlm"]
    assert got["names"][2] == ["reference", "vlm"]
    assert "grasp-2d" in got["names"][3]
