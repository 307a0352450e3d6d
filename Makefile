# One-command entry points: `make demo` and `make test` work on a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	@# setuptools warns on every editable install of a flat layout (folders beside the package
	@# could shadow it on import; eventstl has none): not something a user can act on.
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# The paper's physical demo on the full simulated stack: base station, one `eventstl robot`
# per robot driving a simulated Create 2 through pycreate2 over a pty, and a world process.
demo: $(STAMP)
	$(BIN)/eventstl check examples/paper_physical.yaml
	$(BIN)/eventstl sim examples/paper_physical.yaml --out runs/paper-physical

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n 4

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/eventstl bench

clean:
	rm -rf $(VENV) build *.egg-info
