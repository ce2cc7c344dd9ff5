# Thin wrappers: the README's two commands are `bash scripts/demo.sh` and `bash scripts/test.sh`
# (no make needed on a fresh machine); `make demo` / `make test` call the same scripts.
.PHONY: setup demo test clean

setup:
	bash scripts/setup.sh

demo:
	bash scripts/demo.sh

test:
	bash scripts/test.sh

clean:
	rm -rf out .venv
