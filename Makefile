# Every target works on a fresh machine with only python3: it builds .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench docs clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/jaxmdp demo --out demo-output

# pytest exits 5 when it collects nothing; that is a failure here, as any non-zero exit is.
# Two workers: most of the suite's time is XLA compiling on one core each (tests/conftest.py
# adds flags that make each CPU compile cheaper; JAXMDP_TEST_DEFAULT_COMPILER=1 runs the suite
# with the default compiler). loadfile runs each test file on one worker, so the tests of a
# file share its compiled programs and module fixtures (the notebooks, the wheel, solved
# MDPs); a split file would compile them twice.
# tests/conftest.py orders the files, longest first (--no-loadscope-reorder keeps that order).
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

lint: $(STAMP)
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .

# The documentation site (MkDocs, strict: any warning, e.g. a broken reference or a public
# name missing from the API reference, fails). Renders the notebooks the test suite executed
# (docs/notebooks/); executes only those without a fresh copy.
DOCS_STAMP := $(VENV)/.installed-docs
$(DOCS_STAMP): $(STAMP)
	$(BIN)/python -m pip install -q -e ".[test,docs]"
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/python -m mkdocs build --strict

bench: $(STAMP)
	$(BIN)/jaxmdp bench

clean:
	rm -rf $(VENV) demo-output .pytest_cache build/site build/api-source docs/notebooks docs/reference
