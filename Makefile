# make demo: the main job on built-in data.  make test: the suite.  Both set everything up first.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: install
	$(BIN)/cellsim demo --out out

test: install
	$(BIN)/python -m pytest -q

bench: install
	$(BIN)/python perf/run.py

clean:
	rm -rf $(VENV) out build *.egg-info
