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
# Byte-compile the project's own modules (pip compiles what it installs, not an editable project):
# without it every worker process compiles them from source whenever bytecode is not written
# (PYTHONDONTWRITEBYTECODE, a read-only checkout). compileall skips modules already up to date.
.venv/bin/python -m compileall -q pipeline lopoly validator
# Compile the bake's numba kernels now, by building generated assets (pipeline/run/warmup.py), and the
# validator's shaders, by validating them (validator/warmup.py: the GL driver keeps them in its shader
# cache), so the first real build and validation do not pay for them; again whenever the install, the
# kernels, the shaders or the renderer change.
if [ ! -f .venv/.warm ] || [ .venv/.installed -nt .venv/.warm ] || [ -n "$(find pipeline/compute pipeline/mesh shaders validator/render.py validator/morphology.py -newer .venv/.warm -name '*.py' -o -newer .venv/.warm -name '*.glsl' -o -newer .venv/.warm -name '*.vert' -o -newer .venv/.warm -name '*.frag')" ]; then
    .venv/bin/python -m validator.warmup
    touch .venv/.warm
fi
