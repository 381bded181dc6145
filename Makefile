# Two commands for a newcomer: `make demo` (the simulated office tour) and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	@echo "compiling the vanishing-point kernels once (about 20 s; cached after that)"
	$(BIN)/python -m vnav.common.vp_kernels
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/vnav demo --out out/demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache
