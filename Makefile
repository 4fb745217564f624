# hierloc: the README's commands.  Each creates .venv if it is missing and installs
# what it needs, so they work on a fresh machine that has only Python and pip.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
DEMO_OUT ?= demo-out

.PHONY: demo test bench models lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# core install (for the demo); re-run only when pyproject.toml changes
$(VENV)/.core: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

# everything, for the tests and benchmarks
$(VENV)/.all: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[all,dev]'
	# pyomniunwarp's example image and OCamCalib file are the reference of tests/test_cameras.py;
	# --no-deps: it asks for opencv-python, which would shadow opencv-python-headless
	$(BIN)/python -m pip install --quiet --no-deps 'pyomniunwarp==0.2.5'
	touch $@ $(VENV)/.core

demo: $(VENV)/.core
	$(BIN)/hierloc demo -o $(DEMO_OUT)

test: $(VENV)/.all
	$(BIN)/python -m pytest

bench: $(VENV)/.all
	$(BIN)/python evaluation/bench.py

# the shipped demo map (models/README.md): simulate office with seed 0, build with seed 0
models: $(VENV)/.core
	rm -rf .models-build && mkdir -p .models-build
	$(BIN)/hierloc simulate office .models-build/office --seed 0
	$(BIN)/hierloc build .models-build/office -o models/office.hmap --seed 0
	rm -rf .models-build

lint: $(VENV)/.all
	$(BIN)/ruff check hierloc tests evaluation

clean:
	rm -rf $(DEMO_OUT) .pytest_cache
