#!/usr/bin/env bash
# Set up everything lopoly needs on a fresh Debian machine: system libraries, a virtualenv, the project.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
bash scripts/install_system_deps.sh
if [ ! -x .venv/bin/python ] || [ pyproject.toml -nt .venv/.installed ]; then
    "$PYTHON" -m venv .venv
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e '.[test]'
    touch .venv/.installed
fi
