# The README's two commands are `make demo` and `make test`; both set up everything on a fresh Debian machine.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
OUT    ?= out

.PHONY: setup demo test system-deps clean

# Mesa's EGL + llvmpipe so moderngl renders without a GPU (installed only when missing).
system-deps:
	@bash scripts/install_system_deps.sh

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: system-deps $(STAMP)

demo: setup
	$(VENV)/bin/lopoly build assets_in -o $(OUT) --config assets_in/assets.toml
	$(VENV)/bin/lopoly validate $(OUT) --report $(OUT)/report

test: setup
	$(VENV)/bin/pytest -q tests

clean:
	rm -rf $(OUT) $(VENV)
