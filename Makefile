# agrivision: `make demo` and `make test` each work alone on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.agrivision-installed
EXTRAS := export,cluster,dev

.PHONY: setup system-deps test demo lint bench clean

setup: system-deps $(STAMP)

# Open3D's wheel links against libusb-1.0; install it when we can, else say how. Debian's
# chromium runs the report's browser test: installed when we can, else that test skips.
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "Installing libusb-1.0-0 (needed by Open3D)"; \
	    (apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || \
	     (apt-get update -q >/dev/null && apt-get install -y -q libusb-1.0-0 >/dev/null)) || \
	    { echo "apt-get could not install libusb-1.0-0" >&2; exit 1; }; \
	  else \
	    echo "Open3D needs libusb-1.0-0; run: sudo apt-get install -y libusb-1.0-0" >&2; exit 1; \
	  fi; \
	fi
	@if ! command -v chromium >/dev/null; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "Installing chromium (the report's browser test)"; \
	    (apt-get install -y -q chromium >/dev/null 2>&1 || \
	     (apt-get update -q >/dev/null && apt-get install -y -q chromium >/dev/null 2>&1)) || \
	    echo "apt-get could not install chromium: the browser test will skip" >&2; \
	  else \
	    echo "the browser test needs chromium (sudo apt-get install -y chromium); it will skip" >&2; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[$(EXTRAS)]"
	@touch $(STAMP)

# The import layers first (import-linter contract in pyproject.toml), then the tests.
# pytest exits 5 when it collected nothing: treat that as a failure, a run must execute tests.
test: setup
	$(BIN)/lint-imports --no-cache
	@$(BIN)/python -m pytest -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

demo: setup
	$(BIN)/agrivision demo --out out/demo

lint: setup
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/lint-imports --no-cache
	$(BIN)/mypy src

bench: setup
	for b in sim_fps label_projection guidance_ms crop_lines_ms segmentation_fps voxel_map batch_throughput; do \
		$(BIN)/python benchmarks/$$b.py || exit 1; done

clean:
	rm -rf $(VENV) out build dist src/*.egg-info .pytest_cache
