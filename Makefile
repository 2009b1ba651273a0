# Two commands on a fresh machine: `make demo` and `make test`. Both set up .venv when needed.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup test demo bench clean app app-setup

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# torch first: 2.13.0 is the CPU build on this machine's disk; the package's range then installs nothing more.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

setup: $(STAMP)

# pytest exits 5 when it collected no tests; that must fail, not pass silently.
test: $(STAMP)
	@$(PY) -m pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

demo: $(STAMP)
	$(VENV)/bin/langservo demo

bench: $(STAMP)
	$(PY) bench/segmentation.py
	$(PY) bench/control.py
	$(PY) bench/sim.py

# The web page (optional extra). app-setup also installs what its browser tests drive: Playwright on
# Debian's Chromium (`playwright install` cannot download a browser here); apt needs root.
app-setup: $(STAMP)
	$(PY) -m pip install --quiet -e '.[app,app-test]'
	@test -x /usr/bin/chromium || { apt-get update -qq && apt-get install -y -qq chromium; }

app: $(STAMP)
	$(PY) -m pip install --quiet -e '.[app]'
	$(VENV)/bin/langservo app

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
