"""``python -m recovlm`` runs the command line, as the ``recovlm`` console script does."""

from recovlm.cli import main

main()
