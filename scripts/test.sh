#!/usr/bin/env bash
# Set up with the test, optional-backend, Ray, optimizer, tracker, export and openpi extras,
# lint, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh "dev,anthropic,hf,ray,optimize,log,export,openpi"
# The report test opens report.html in headless Chromium (Debian's package).
if ! command -v chromium >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "test: installing chromium for the report rendering test"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null \
    || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }
fi
# the lint rules of pyproject.toml ([tool.ruff]): a finding fails the run before the tests
.venv/bin/ruff check --quiet src tests benchmarks scripts
exec .venv/bin/python -m pytest "$@"
