#!/usr/bin/env bash
# Set up with the test and optional-backend extras, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh "dev,anthropic,hf"
exec .venv/bin/python -m pytest "$@"
