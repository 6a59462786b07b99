# Two commands a newcomer needs: `make demo` and `make test`. Both set up everything on
# first use (underlay venv from requirements.txt, colcon overlay in install/) and are
# quick when nothing changed.
SHELL := /bin/bash
PYTHON ?= python3
ROOT := $(CURDIR)
VENV := $(ROOT)/.venv
VENV_STAMP := $(VENV)/.installed
BUILD_STAMP := $(ROOT)/install/.built
SOURCES := $(shell find src -type f -not -path '*/__pycache__/*' -not -name '*.pyc' 2>/dev/null)
OUT ?= out
BENCH_ARGS ?=

.PHONY: all venv build demo test lint unit graph bench report table3 clean distclean

all: build

venv: $(VENV_STAMP)
$(VENV_STAMP): requirements.txt
	@echo "== underlay: creating $(VENV) (ROS 2 Jazzy from PyPI wheels, pinned in requirements.txt)"
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
	@touch $@

build: $(BUILD_STAMP)
$(BUILD_STAMP): $(VENV_STAMP) $(SOURCES)
	@echo "== overlay: colcon build (src/ -> install/)"
	CMAKE_PREFIX_PATH=$(VENV) ./env.sh colcon build --symlink-install --event-handlers console_direct- \
	  --cmake-args -DPython3_EXECUTABLE=$(VENV)/bin/python -DBUILD_TESTING=OFF
	@touch $@

# The main job: the headline comparison through the node graph.
demo: build
	./env.sh piezo-experiment demo --out $(OUT)/demo

lint: build
	./env.sh ruff check src test tools
	./env.sh lint-imports
	./env.sh python tools/param_reference.py --check   # docs/parameters.md is what the tables generate

unit: build
	./env.sh python -m pytest -q src

graph: build
	./env.sh python -m pytest -q test

test: build
	./env.sh ruff check src test tools
	./env.sh lint-imports
	./env.sh python tools/param_reference.py --check   # docs/parameters.md is what the tables generate
	# The cores' unit tests share the two cores (xdist); the graph tests run one at a time, since
	# their real-time graphs need the CPU they were written for. The slowest are listed at the end.
	./env.sh python -m pytest -q -n 2 src
	./env.sh python -m pytest -q --durations=15 test

bench: build
	./env.sh python -m piezo_experiments.bench --out $(OUT)/bench $(BENCH_ARGS)

report: build
	./env.sh piezo-experiment report --out $(OUT)/report

table3: build
	./env.sh piezo-experiment table3 --out $(OUT)/table3

clean:
	rm -rf build install log

distclean: clean
	rm -rf $(VENV) $(OUT)
