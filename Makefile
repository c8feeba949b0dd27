# Two entry points for a fresh machine with Python 3.11:
#   make demo   -> sets up .venv and runs the whole pipeline on the bundled samples
#   make test   -> sets up .venv and runs the test suite
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# a third MCAP implementation for the tests (TypeScript @mcap/core), when npm is here
MCAPJS := $(CURDIR)/$(VENV)/mcapjs
# the browser test (Rerun's web viewer in headless Chromium): Debian chromium + npm playwright-core
BROWSERJS := $(CURDIR)/$(VENV)/browserjs
BROWSER := $(VENV)/.browser
# the test runs on two pytest-xdist workers, one per core (whole files to a worker, so a module's
# fixtures are made once); TEST_WORKERS=0 runs them in this process
TEST_WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

.PHONY: demo test test-slow lint bench clean browser

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	@echo "installing trackforce and its dependencies into $(VENV) (log: $(VENV)/install.log) ..."
	@( $(BIN)/python -m pip install --upgrade pip && $(BIN)/python -m pip install -e ".[test]" ) > $(VENV)/install.log 2>&1 \
		|| { tail -40 $(VENV)/install.log; echo "install failed: see $(VENV)/install.log"; exit 1; }
	@if command -v npm >/dev/null 2>&1; then \
		npm install --silent --no-audit --no-fund --prefix $(MCAPJS) @mcap/core@2 @foxglove/wasm-zstd@1 >> $(VENV)/install.log 2>&1 \
		|| echo "(npm could not install @mcap/core: that MCAP check will be skipped)"; fi
	touch $(STAMP)

# chromium from apt (when root and missing) and playwright-core from npm (when npm is here);
# where either cannot be installed the browser test is skipped and says why
$(BROWSER): $(STAMP)
	@if [ ! -x /usr/bin/chromium ] && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing Debian chromium for the browser test (log: $(VENV)/browser.log) ..."; \
		( apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium ) \
			>> $(VENV)/browser.log 2>&1 || echo "(could not install chromium: the browser test will be skipped)"; fi
	@if command -v npm >/dev/null 2>&1; then \
		npm install --silent --no-audit --no-fund --prefix $(BROWSERJS) playwright-core@1 >> $(VENV)/browser.log 2>&1 \
		|| echo "(npm could not install playwright-core: the browser test will be skipped)"; fi
	touch $(BROWSER)

browser: $(BROWSER)

demo: $(STAMP)
	$(BIN)/trackforce demo --out demo-output

test: $(STAMP) $(BROWSER)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy --ignore-missing-imports estimator schemas ingest viz trackforce samples tests bench
	TRACKFORCE_MCAPJS_DIR=$(MCAPJS) TRACKFORCE_BROWSERJS_DIR=$(BROWSERJS) $(PYTEST)

test-slow: $(STAMP) $(BROWSER)
	TRACKFORCE_MCAPJS_DIR=$(MCAPJS) TRACKFORCE_BROWSERJS_DIR=$(BROWSERJS) $(PYTEST) -m slow

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy --ignore-missing-imports estimator schemas ingest viz trackforce samples tests bench

bench: $(STAMP)
	for f in bench/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) demo-output build *.egg-info
