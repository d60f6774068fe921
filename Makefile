# labrig: `make test` and `make demo` work on a fresh machine with only Python and PyPI.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: test typecheck demo bench clean venv

$(STAMP): pyproject.toml setup.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# mypy cannot follow setuptools' package-dir mapping (instruments/ -> labrig.instruments, ...),
# so typecheck installs a plain copy of the package, as a user gets it, into build/typecheck/
# (offline: the venv's setuptools builds it; build/lib goes first, or a module deleted from the
# tree would linger in the copy) and checks that one package; the configuration is
# [tool.mypy] in pyproject.toml. Messages name the copy: build/typecheck/labrig/instruments/x.py
# is instruments/x.py.
TC := build/typecheck
typecheck: $(STAMP)
	rm -rf $(TC)/labrig $(TC)/labrig-*.dist-info $(TC)/bin build/lib build/bdist.* && mkdir -p $(TC)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation --no-compile --target $(TC) .
	cd $(TC) && $(abspath $(BIN))/python -m mypy --config-file $(CURDIR)/pyproject.toml -p labrig

# the Any count is asserted against its budget by tests/test_layers.py, and printed first.
# The suite runs on TEST_WORKERS pytest-xdist processes (0: in this process), one test file at
# a time each (--dist loadfile), so a module's fixtures (a campaign, a fit, a LocalCluster) are
# built once, the longest files first (tests/conftest.py; the fits of the truths are shared
# between the workers, tests/fit_shared.py); every port is picked free, every file is in the
# worker's own tmp_path.
TEST_WORKERS ?= 2
test: typecheck
	$(BIN)/python tests/test_layers.py
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

demo: $(STAMP)
	rm -rf data/runs/demo.h5 data/runs/demo-report
	$(BIN)/labrig campaign --sim --out data/runs/demo.h5

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info
