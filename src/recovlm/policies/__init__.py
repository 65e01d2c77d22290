"""Policies pick the next action from an observation: the classical reference controller, the
VLM controller, and the OpenVLA baseline. :mod:`recovlm.policies.factory` maps ids to them."""
