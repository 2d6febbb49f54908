# Two commands set everything up on a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: run test test-fast lint bench chromium cc clean screenshot explore

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The web UI tests drive Debian's chromium (never a browser downloaded by Playwright);
# install it once when it is missing.
chromium:
	@test -x /usr/bin/chromium || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium >/dev/null; }

run: $(STAMP)
	$(BIN)/quadteleop run $(ARGS)

# The Omega.3 adapter's tests compile a fake of the SDK's C library with the system compiler.
cc:
	@command -v cc >/dev/null || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq gcc >/dev/null; }

# The lint runs first: any lint, format or type error fails `make test`, and so CI.
test: $(STAMP) chromium cc lint
	MPLBACKEND=Agg $(BIN)/python -m pytest -q

# The fast tier, to run after each change: the laws, models, decoders, files and virtual time,
# without the browser, the real-time processes and the slow experiments (pytest markers).
test-fast: $(STAMP) cc
	QUADTELEOP_TEST_TIER=fast MPLBACKEND=Agg $(BIN)/python -m pytest -q -m "not browser and not realtime and not slow"

# The properties (hypothesis) with fresh random examples rather than the suite's fixed seed:
# a search for new counterexamples, to pin with @example when one turns up.
explore: $(STAMP) cc
	HYPOTHESIS_PROFILE=explore MPLBACKEND=Agg $(BIN)/python -m pytest -q -m hypothesis

# The README's picture of the web UI (the browser test that takes it, writing here).
screenshot: $(STAMP) chromium
	QUADTELEOP_SCREENSHOT=$(CURDIR)/docs/screenshot.png MPLBACKEND=Agg $(BIN)/python -m pytest -q \
	  tests/test_webui.py -k screenshot_of_the_running_ui

# ruff on everything; mypy --strict on the packages (its configuration: pyproject.toml).
LINTED := core master slave link channel probe world sessions webui quadteleop tests bench tools
lint: $(STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python bench/bench_jit.py
	$(BIN)/python bench/bench_sweep.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .mypy_cache .ruff_cache
