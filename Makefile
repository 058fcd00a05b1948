# The README's two commands: `make demo` and `make test`. Each sets itself up.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
RUNTIME_STAMP := $(VENV)/.runtime-stamp
WEB    := clients/web
NODE_STAMP := $(WEB)/node_modules/.installed-stamp

.PHONY: demo test setup lint bench clean

setup: $(STAMP) $(NODE_STAMP)

# everything: the runtime, the test and dev extras (`make test`, `make lint`)
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,dev]'
	touch $@ $(RUNTIME_STAMP)

# the runtime only (`make demo`); a full install above includes it
$(RUNTIME_STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e .
	touch $@

# three.js for the viewer, from the npm registry, served locally (no CDN)
$(NODE_STAMP): $(WEB)/package.json
	cd $(WEB) && npm install --no-audit --no-fund --loglevel=error
	touch $@

demo: $(RUNTIME_STAMP) $(NODE_STAMP)
	$(VENV)/bin/egonorm serve --config configs/default.toml

test: setup
	$(PY) -m pytest -q

lint: setup
	$(VENV)/bin/ruff check egonorm_core server clients/python benchmarks
	$(VENV)/bin/mypy egonorm_core server/egonorm_server server/egonorm_cli server/egonorm_eval

bench: setup
	$(VENV)/bin/egonorm bench core --quick

clean:
	rm -rf $(VENV) $(WEB)/node_modules .pytest_cache
