# gyrofree: every target creates or reuses the local virtual environment .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: env demo test lint bench accuracy e2e proto clean

env: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gyrofree demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check toolkit converters tests benchmarks

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

accuracy: $(STAMP)
	$(BIN)/python -m benchmarks.accuracy

e2e: $(STAMP)
	$(BIN)/python -m pytest -q -m e2e tests/test_e2e_browser.py

# Regenerate the protobuf modules from schemas/*.proto (the single source of truth).
proto: $(STAMP)
	$(BIN)/python -m grpc_tools.protoc -Ischemas --python_out=toolkit/archive/codec/pb schemas/gyrofree/v*/*.proto

clean:
	rm -rf $(VENV) build *.egg-info gyrofree-demo
