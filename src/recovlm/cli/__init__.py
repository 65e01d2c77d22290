"""The ``recovlm`` command line: list tasks, run episodes and task-level suites, run the
paper's release-format cases, dry-run prompts, run sweeps, compare runs, export and generate
data, write reports, fetch the robot assets.

Each command is a thin layer over the library: parse options, build the task and the policy,
call the library function a Python user would call, print a table. Errors a user can fix are
printed as one clear line with a non-zero exit code, never as a traceback. One module per
command group, each registering its commands on the one Typer ``app`` of :mod:`.common`:

- :mod:`.info`: ``tasks``, ``fetch-assets``, ``spec``, ``grade``, ``cases``, ``prompts``;
- :mod:`.run`: ``run``, ``robot-server``;
- :mod:`.sweep`: ``bench``;
- :mod:`.optimize`: ``optimize``, ``optimize-adaptive``;
- :mod:`.results`: ``compare``, ``export``, ``generate``, ``report``;
- :mod:`.show`: the tables they print. Nothing in the library imports this package.
"""

# the commands, registered in the order `recovlm --help` lists them
from recovlm.cli import info, run, sweep, optimize, results  # noqa: F401
from recovlm.cli.common import app, fail, main

__all__ = ["app", "fail", "main"]
