# zfleet: `make demo` runs the main job, `make test` runs the test suite.
# Both build .venv from nothing (Python 3.11 + make are all a fresh machine needs).
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/zfleet run containment-obstacles

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/pip install -q -e '.[test,bench]' && $(BIN)/python -m bench && $(BIN)/python -m bench.physics

clean:
	rm -rf $(VENV) runs build *.egg-info
