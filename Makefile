# One-command entry points: `make demo` and `make test` work on a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# Python must keep its compiled-module cache (__pycache__, git-ignored): with
# PYTHONDONTWRITEBYTECODE set, as some shells and containers do, every process the suite starts
# (hundreds of `python -m eventstl ...`) and every pytest worker recompiles eventstl and
# rewrites the tests from source (collecting the suite: 9.6 s of CPU per worker, 3.4 s cached).
unexport PYTHONDONTWRITEBYTECODE

.PHONY: install demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	@# pip >= 21.3 installs a pyproject project in editable mode (PEP 660); the venv's own pip
	@# is newer on any current Python, so nothing is downloaded for it.
	$(BIN)/pip install --quiet --disable-pip-version-check 'pip>=21.3'
	@# setuptools warns on every editable install of a flat layout (folders beside the package
	@# could shadow it on import; eventstl has none): not something a user can act on.
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# The paper's physical demo on the full simulated stack: base station, one `eventstl robot`
# per robot driving a simulated Create 2 through pycreate2 over a pty, and a world process.
demo: $(STAMP)
	$(BIN)/eventstl check examples/paper_physical.yaml
	$(BIN)/eventstl sim examples/paper_physical.yaml --out runs/paper-physical

# --dist loadgroup: tests marked with one xdist_group run on one worker, so a module fixture
# they share (tests/test_stack.py's full-stack demo run) runs once, not once per worker.
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n 4 --dist loadgroup

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/eventstl bench

clean:
	rm -rf $(VENV) build *.egg-info
