"""Prompt templates run sandboxed (issue 26, point 7): a user's prompt folder (RECOVLM_PROMPTS,
a config's ``prompt_dir``) cannot read the environment or run commands, and a folder that
tries, or does not parse, is refused in one line before any episode runs."""

from __future__ import annotations

from pathlib import Path

import jinja2
import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.prompting import templates
from recovlm.prompting.templates import PromptDirError, builtin_prompt_dir, check_prompt_dir

ESCAPES = [
    "{{ lipsum.__globals__.os.environ.OPENAI_API_KEY }}",
    "{{ cycler.__init__.__globals__.os.popen('id').read() }}",
    "{{ ''.__class__.__mro__[1].__subclasses__() }}",
    "{{ (x|attr('__class__')) }}",
    "{{ namespace['__init__'] }}",
    "{{ joiner() }}",
]


def _user_dir(tmp_path: Path, extra: str = "") -> Path:
    root = tmp_path / "prompts"
    (root / "motion" / "generic").mkdir(parents=True)
    system = (builtin_prompt_dir() / "motion" / "generic" / "system.j2").read_text()
    (root / "motion" / "generic" / "system.j2").write_text(system + "\nTRUSTED USER LINE\n" + extra)
    return root


@pytest.mark.parametrize("escape", ESCAPES)
def test_a_template_that_reaches_outside_is_refused_at_load(tmp_path, escape):
    root = _user_dir(tmp_path, escape)
    with pytest.raises(PromptDirError, match=r"system\.j2:\d+: "):
        check_prompt_dir(root, templates.environment.__wrapped__(None))


def test_the_sandbox_holds_where_the_load_check_cannot_see(tmp_path):
    env = templates.environment.__wrapped__(None)
    assert set(env.globals) <= set(templates.TEMPLATE_GLOBALS)
    tmpl = env.from_string("{{ f.__globals__ }}")
    with pytest.raises(jinja2.exceptions.SecurityError):
        tmpl.render(f=lambda: None)
    with pytest.raises(jinja2.exceptions.UndefinedError):
        env.from_string("{{ lipsum() }}").render()


def test_a_hostile_folder_stops_the_run_before_any_episode(tmp_path, monkeypatch):
    root = _user_dir(tmp_path, ESCAPES[0])
    monkeypatch.setenv("RECOVLM_PROMPTS", str(root))
    monkeypatch.setenv("OPENAI_API_KEY", "sk-must-not-leak")
    templates.environment.cache_clear()
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["run", "target-reach", "--policy", "vlm", "--vlm",
                                      "literal:", "--strategy", "full", "--episodes", "1",
                                      "--no-frames", "--out", str(out)])
    templates.environment.cache_clear()
    assert result.exit_code != 0 and "Traceback" not in result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "__globals__" in errors[0] and "system.j2" in errors[0]
    assert not (out / "episodes.jsonl").exists()
    assert "sk-must-not-leak" not in result.output


def test_a_missing_folder_is_one_line(tmp_path):
    with pytest.raises(PromptDirError, match="is not a folder"):
        templates.environment.__wrapped__(str(tmp_path / "nowhere"))


def test_a_safe_user_folder_overrides_the_builtin_words(tmp_path, monkeypatch):
    monkeypatch.setenv("RECOVLM_PROMPTS", str(_user_dir(tmp_path)))
    templates.environment.cache_clear()
    out = tmp_path / "dry"
    result = CliRunner().invoke(app, ["prompts", "target-reach", "--strategy", "full",
                                      "--seed", "0", "--out", str(out)])
    templates.environment.cache_clear()
    assert result.exit_code == 0, result.output
    texts = [p.read_text() for p in out.glob("*.txt")]
    assert texts and all("TRUSTED USER LINE" in t for t in texts)


def test_the_shipped_templates_pass_the_check_a_user_folder_gets():
    check_prompt_dir(builtin_prompt_dir(), templates.environment.__wrapped__(None))
