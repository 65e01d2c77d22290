"""Prompting: strategies (the paper's three optimizations as parts), text templates kept as
files under ``recovlm/prompts/``, visual overlays, answer models and the per-step query
builder used by :class:`recovlm.policies.vlm_policy.VLMPolicy`."""

from recovlm.prompting.answers import (ALIGNED, ContinuousMove, ContinuousRotation, action_model,
                                       axis_action_model, axis_move_model, move_model)
from recovlm.prompting.axes import Axis, task_axes
from recovlm.prompting.builder import PromptBuilder, Query, visual_elements_for
from recovlm.prompting.strategy import (PRESETS, STRATEGIES, Strategy, get_strategy,
                                        register_strategy, strategy_ids)
from recovlm.prompting.templates import ANALYSIS_PLACEHOLDER

__all__ = [
    "ALIGNED", "ANALYSIS_PLACEHOLDER", "Axis", "ContinuousMove", "ContinuousRotation",
    "PRESETS", "PromptBuilder", "Query", "STRATEGIES", "Strategy", "action_model",
    "axis_action_model", "axis_move_model", "get_strategy", "move_model", "register_strategy",
    "strategy_ids", "task_axes", "visual_elements_for",
]
