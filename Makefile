# Set-up and main jobs. Each target creates .venv and installs the package into it first.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: demo test lint typecheck docs bench clean

$(BIN)/.installed: pyproject.toml setup.py mecc_nlp/methods/nlp/blockkkt.c
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

## the main job: the RPV design (full state, N = 25) and its report
demo: $(BIN)/.installed
	$(BIN)/mecc-nlp design rpv_lateral

## the test suite
test: $(BIN)/.installed
	$(BIN)/python -m pytest

lint: $(BIN)/.installed
	$(BIN)/ruff check mecc_nlp scenarios tests benchmarks examples
	$(BIN)/ruff format --check mecc_nlp scenarios tests benchmarks examples

## the static type check of the package (mypy, configured in pyproject.toml's [tool.mypy])
typecheck: $(BIN)/.installed
	$(BIN)/mypy

## the documentation site, docs/_build/html/index.html: the pages (docs/*.md), the API reference from the
## docstrings, every CLI option from the parser, the RPV figures (drawn afresh: about 20 s); any warning
## (a broken link or cross-reference, a docstring's markup, a public name without a docstring) fails it
$(BIN)/.docs-installed: $(BIN)/.installed pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[docs]'
	touch $@

docs: $(BIN)/.docs-installed
	rm -rf docs/_generated/reproduction
	$(BIN)/sphinx-build -W --keep-going -n -q -b html docs docs/_build/html

## performance (not part of the tests): the paper's rows by the three methods, then the
## scaling benchmarks, which write benchmarks/RESULTS.md, then the NLP's memory against its
## estimate, COMPleib by the three methods, the compensators of Table 3 and the post-check of
## transformed (sampled, compensator) plants against the static one (about 50 minutes)
bench: $(BIN)/.installed
	$(BIN)/python benchmarks/paper_tables.py
	$(BIN)/python benchmarks/scaling.py
	$(BIN)/python benchmarks/memory.py
	$(BIN)/python benchmarks/compleib.py
	$(BIN)/python benchmarks/compensator.py
	$(BIN)/python benchmarks/transforms.py
	$(BIN)/python benchmarks/nlp_options.py
	$(BIN)/python benchmarks/nlp.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache docs/_build docs/_generated
