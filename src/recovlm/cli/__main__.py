"""``python -m recovlm.cli``: the ``recovlm`` command."""

from recovlm.cli.common import main

main()
