# Two entry points on a fresh machine: `make demo` (the paper's experiment) and `make test`.
# Each creates or updates the virtual environment (real Jazzy rclpy and messages from PyPI)
# and installs the package into it first.

PYTHON ?= python3
VENV ?= .venv
BIN := $(abspath $(VENV))/bin
DEPS_STAMP := $(VENV)/.deps-installed
PKG_STAMP := $(VENV)/.package-installed
SOURCES := $(shell find wmr_backstepping config launch -type f \( -name '*.py' -o -name '*.yaml' \)) \
	setup.py setup.cfg package.xml resource/wmr_backstepping

# ament_index lookups need the venv prefix (the wheels put share/ament_index there).
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: venv demo compare simulate test lint bench clean

venv: $(PKG_STAMP)

$(DEPS_STAMP): requirements-standalone.txt requirements-dev.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements-dev.txt
	@touch $@

$(PKG_STAMP): $(DEPS_STAMP) $(SOURCES)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation --force-reinstall .
	@touch $@

demo: venv
	$(BIN)/demo $(if $(SCENARIO),--params $(SCENARIO)) $(if $(OUT),--out $(OUT))

compare: venv
	$(BIN)/compare --out $(or $(OUT),results/comparison)

simulate: venv
	$(BIN)/simulate $(or $(SCENARIO),paper_circle.yaml)

test: venv
	$(BIN)/pytest -q -p no:cacheprovider

lint: venv
	$(BIN)/pytest -q -p no:cacheprovider test/test_flake8.py test/test_pep257.py

bench: venv
	$(BIN)/python benchmarks/bench_graph.py

clean:
	rm -rf $(VENV) build install log *.egg-info
