# Two entry points that work on a fresh clone with only Python >= 3.11:
#   make demo   -- headline demo: writes figures and summary.json to $(DEMO_OUT)
#   make test   -- the whole test suite
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
DEMO_OUT ?= demo-output

.PHONY: demo test venv clean mutants

$(BIN)/cortege: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(BIN)/cortege

venv: $(BIN)/cortege

demo: venv
	$(BIN)/cortege reproduce --out $(DEMO_OUT)
	@echo "figures, report.md and summaries written to $(DEMO_OUT)/"

test: venv
	$(BIN)/python -m pytest

# plants known bugs one at a time in a copy of src/ and reports any the tests miss (not part of CI: ~5 min)
mutants: venv
	$(BIN)/python bench/mutants.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
