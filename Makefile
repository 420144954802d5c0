# gyrofree: every target creates or reuses the local virtual environment .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: env demo test test-rerun-oldest lint bench accuracy e2e proto clean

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

# The supported rerun-sdk range is tested at both ends: .venv gets the newest release pip finds in the range,
# this second environment the oldest, and runs the tests that use rerun (the view) there again.
RERUN_OLDEST := 0.41.0
VENV_RERUN   := .venv-rerun-$(RERUN_OLDEST)
VIEW_TESTS   := tests/test_view_rrd.py tests/test_view_cli.py tests/test_view_units.py tests/test_view_memory.py

$(VENV_RERUN)/.installed-stamp: pyproject.toml
	test -x $(VENV_RERUN)/bin/python || $(PYTHON) -m venv $(VENV_RERUN)
	$(VENV_RERUN)/bin/python -m pip install --quiet --upgrade pip
	$(VENV_RERUN)/bin/python -m pip install --quiet -e '.[dev]' 'rerun-sdk==$(RERUN_OLDEST)'
	touch $@

test-rerun-oldest: $(VENV_RERUN)/.installed-stamp
	$(VENV_RERUN)/bin/python -c "import rerun; assert rerun.__version__ == '$(RERUN_OLDEST)', rerun.__version__"
	$(VENV_RERUN)/bin/python -m pytest -q -p no:cacheprovider $(VIEW_TESTS)

lint: $(STAMP)
	$(BIN)/ruff check toolkit converters tests benchmarks

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

accuracy: $(STAMP)
	$(BIN)/python -m benchmarks.accuracy

# Headless Chromium renders Rerun's web viewer: Debian's chromium package, installed here when missing (root,
# as in CI); without it the browser test is skipped with that reason.
e2e: $(STAMP)
	@command -v chromium >/dev/null || command -v chromium-browser >/dev/null || { \
	  echo "make e2e: chromium is missing; installing Debian's chromium (apt-get install -y chromium)"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) \
	  || echo "make e2e: could not install chromium; tests/test_e2e_browser.py will be skipped"; }
	$(BIN)/python -m pytest -q -m e2e tests/test_e2e_browser.py

# Compile schemas/*.proto (the single source of truth) into the FileDescriptorSet the message classes are built from.
proto: $(STAMP)
	$(BIN)/python -m grpc_tools.protoc -Ischemas --include_imports --descriptor_set_out=toolkit/archive/codec/gyrofree.binpb schemas/gyrofree/v*/*.proto

clean:
	rm -rf $(VENV) .venv-rerun-* build *.egg-info gyrofree-demo
