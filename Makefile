# kinlog: everything a fresh clone needs, with only python3, pip and make.
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.kinlog-installed

.PHONY: demo test lint bench schemas clean-venv

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev,cluster,interop,foxglove]'
	$(BIN)/rerun analytics disable >/dev/null 2>&1 || true
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/kinlog demo

# the linters first (ruff, mypy, import layers: pyproject.toml), then the suite
test: $(STAMP) lint
	RERUN_ANALYTICS=false $(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

# kinlog/schemas/*_pb2.py and their type stubs *_pb2.pyi
schemas: $(STAMP)
	$(BIN)/python scripts/gen_schemas.py

clean-venv:
	rm -rf $(VENV)

# the long fuzz run (CI runs 30 cases per target in tests/fuzz)
.PHONY: fuzz
fuzz: $(STAMP)
	KINLOG_FUZZ_CASES=$${KINLOG_FUZZ_CASES:-2000} RERUN_ANALYTICS=false $(BIN)/python -m pytest tests/fuzz -q

# PNGs of the demo session in the rerun viewer (needs Debian's mesa-vulkan-drivers; see scripts/screenshots.py)
.PHONY: screenshots
screenshots: $(STAMP)
	$(BIN)/python scripts/screenshots.py --out docs/screenshots

# the unit tests only (no slow or integration marks; under a minute): `make test` runs everything
.PHONY: test-fast
test-fast: $(STAMP)
	RERUN_ANALYTICS=false $(BIN)/python -m pytest -m "not slow and not integration"
