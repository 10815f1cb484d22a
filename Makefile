# Two commands for a fresh machine: `make demo` and `make test`.
# Every step is idempotent: stamps are keyed on the files that define them, so a
# second run only re-does what changed.

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.deco-stamp-$(shell cat requirements.txt setup.py | sha256sum | cut -c1-16)

.PHONY: test demo venv bench-covis clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -e .
	@rm -f $(VENV)/.deco-stamp-*
	@touch $@

test: venv
	@set +e; $(PY) -m pytest -q tests; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing on purpose" >&2; exit 1; fi; \
	exit $$rc

demo: venv
	@echo "make demo arrives with the localizer (issue 5); nothing to run yet." >&2
	@exit 1

bench-covis: venv
	$(VENV)/bin/deco bench-covis

clean:
	rm -rf $(VENV) build *.egg-info
