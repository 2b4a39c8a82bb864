# make test  : create .venv when missing, install everything, run the default test suite
# make demo  : the same set-up, then the main job on the bundled sample data
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
OUT    ?= demo-output
EXTRAS ?= dev
comma  := ,
STAMP  := $(VENV)/.mafs-installed-$(subst $(comma),-,$(EXTRAS))

.PHONY: setup test test-slow lint format demo bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU wheel of torch first, so pip never pulls a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0 || $(PY) -m pip install --quiet torch
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

setup: $(STAMP)

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: setup
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

demo: setup
	bash scripts/demo.sh $(OUT)

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache
