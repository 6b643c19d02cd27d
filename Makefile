# Two entry points (see README): `make demo` and `make test`. Each sets itself up.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-full mutants bench man man-install docs clean

$(STAMP): pyproject.toml
	@command -v jq >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq jq) \
	  || { echo "examples/cartpole_table.sh and constrained_maze.sh need jq: install it (apt-get install jq)" >&2; exit 1; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	@command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq gcc) \
	  || echo "no C compiler: training falls back to the slower pure-torch loop (install gcc)" >&2
	$(BIN)/python -m oprl_cli.fused --build
	$(MAKE) --no-print-directory man-install
	touch $(STAMP)

demo: $(STAMP)
	PATH="$(abspath $(BIN)):$$PATH" bash examples/demo.sh

test: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest -q -n 2 --dist loadfile tests

test-full: $(STAMP)
	OPRL_SLOW=1 MUJOCO_GL=egl $(BIN)/python -m pytest -q tests

# planted bugs, one at a time in a copy of the tree: every one must make its tests fail
mutants: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python tests/mutants.py

man: $(STAMP)
	$(BIN)/python -m oprl_cli.cli.manpage man/
	$(MAKE) --no-print-directory man-install

# An editable install puts no man pages into the venv (only a wheel does): link them into
# $(VENV)/share/man/man1, where man finds them when $(VENV)/bin is on PATH.
man-install:
	mkdir -p $(VENV)/share/man/man1
	for f in man/*.1; do ln -sf "$(abspath .)/$$f" $(VENV)/share/man/man1/; done

docs: $(STAMP)
	$(BIN)/python -m oprl_cli.formats.docs --write

clean:
	rm -rf $(VENV) demo-out .pytest_cache
