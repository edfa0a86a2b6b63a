# The two commands: `make run` and `make test`. Each creates its own virtualenv first.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: run test lint bench clean browser axe

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

# The service on the simulated PCI-6733 with the 2x2 rig, in real time, journal in ./state (SQLite).
# With no token configured it writes an operator token to state/api-token. Logs: readable lines on a
# terminal, JSON lines when stderr is a file or pipe. STATE_DIR and RUN_ARGS (RUN_ARGS="--port 8080")
# change where it keeps its state and what else it is told.
STATE_DIR ?= state
run: $(STAMP)
	$(BIN)/daqctl serve --rig deploy/rigs/daa-2x2.toml --backend sim --state-dir $(STATE_DIR) $(RUN_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports

# The fast loop (`make check`, under a minute on a quiet machine): the linters, then the unit tests
# that need no browser, no card and no real time by nature, in two processes. Tests marked slow or
# serial are left to `make test`, which still runs everything.
.PHONY: check
check: $(STAMP)
	$(MAKE) lint
	$(BIN)/pytest -n 2 --dist loadfile tests/unit -m "not slow and not hardware and not serial"

# Three test processes (pytest-xdist, a file's tests in one process: its module fixtures start
# once), then, alone, the tests that compare a latency with a bound (marked serial): the other
# processes' load must not be what they measure. Three on two cores: most tests wait on real time
# (a sequence played at the card's pace, a restart, a kill), and with two processes the cores were
# busy 45 % of the run.
TEST_PROCESSES ?= 3
# tools/warm_jit.py compiles the numba code into its cache while the linters run, so that the test
# workers (and the servers the tests start) load it instead of each compiling it cold at once.
test: $(STAMP) browser axe
	$(BIN)/python tools/warm_jit.py & warm=$$!; $(MAKE) lint; lint=$$?; wait $$warm; warmed=$$?; \
		test $$lint -eq 0 && test $$warmed -eq 0
	$(BIN)/pytest -n $(TEST_PROCESSES) --dist loadfile -m "not serial"
	$(BIN)/pytest -m serial

# The browser tests drive Debian's chromium through Playwright (never a browser Playwright downloads).
# Installed here when missing and the machine allows it (root, apt-get); otherwise those tests are
# skipped with the command to run (in CI, env CI set, they fail instead).
CHROMIUM ?= /usr/bin/chromium
browser:
	@if [ ! -x "$(CHROMIUM)" ]; then \
	  if [ "$$(id -u 2>/dev/null)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian's chromium for the browser tests"; \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends chromium; \
	  else \
	    echo "no $(CHROMIUM): the browser tests will be skipped (install it: sudo apt-get install chromium)"; \
	  fi; \
	fi

# The accessibility audit's axe-core, a test-only npm dependency (tests/browser/package.json and its
# lock), injected into the page by the browser tests; the page never serves it.
AXE := tests/browser/node_modules/axe-core/axe.min.js
axe: $(AXE)
$(AXE): tests/browser/package.json tests/browser/package-lock.json
	@if command -v npm >/dev/null 2>&1; then npm ci --prefix tests/browser --no-audit --no-fund && touch $(AXE); \
	else echo "no npm: the accessibility audit will be skipped (in CI it fails)"; fi

bench: $(STAMP)
	for b in bench/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
