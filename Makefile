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
	@# uv installs the dependencies in ~20 s where pip takes ~65 s of CPU. --compile-bytecode:
	@# with PYTHONDONTWRITEBYTECODE set (as in many shells) every `eventstl` process would
	@# otherwise compile numpy and the rest again (~1.7 s each). --native-tls: the system's CA
	@# certificates, as pip uses. A PIP_INDEX_URL mirror is honoured.
	$(BIN)/pip install --quiet --disable-pip-version-check 'uv>=0.4'
	$(BIN)/uv pip install --quiet --compile-bytecode --native-tls --python $(BIN)/python \
		$(if $(PIP_INDEX_URL),--index-url $(PIP_INDEX_URL)) -e '.[test]'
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
