"""A misspelt option is an error naming it, never silently ignored: the policy factory and the
task-level recoverers name every option they take."""

from __future__ import annotations

import pytest

from recovlm.policies.factory import make_policy
from recovlm.tasklevel.cli import make_recoverer
from recovlm.vlm.options import ModelOptions


def test_a_misspelt_policy_option_is_a_type_error_with_the_closest_name():
    with pytest.raises(TypeError, match="unknown policy option 'stratgy'; did you mean 'strategy'"):
        make_policy("vlm", stratgy="full", vlm="literal:")
    with pytest.raises(TypeError, match="'image_max_sid'; did you mean 'image_max_side'"):
        make_policy("reference", image_max_sid=256)


def test_another_policys_option_is_refused_when_given_and_dropped_when_none():
    with pytest.raises(ValueError, match="'scale' does not apply to --policy vlm"):
        make_policy("vlm", vlm="literal:", scale=2.0)
    # the command line passes every flag; one left at None is not an error
    assert make_policy("reference", openvla_url=None, unnorm_key=None, prompt_dir=None)


def test_model_options_come_once():
    with pytest.raises(TypeError, match="not both"):
        make_policy("vlm", model=ModelOptions(spec="literal:"), vlm="literal:")
    with pytest.raises(ValueError, match="--cache-mode replay needs --cache PATH"):
        make_policy("vlm", vlm="literal:", cache_mode="replay")


def test_a_misspelt_recoverer_option_is_a_type_error():
    with pytest.raises(TypeError, match="replan_round"):
        make_recoverer("reference", replan_round=1)
    with pytest.raises(TypeError, match="unknown model option 'tiemout'; did you mean 'timeout'"):
        ModelOptions.build(spec="literal:", tiemout=3)
