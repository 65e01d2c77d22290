"""Prompt optimization against the simulator (``recovlm optimize``); see :mod:`recovlm.optimize.run`.

Needs the ``optimize`` extra (Optuna, gepa): ``pip install 'recovlm[optimize]'``.
"""
