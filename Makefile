# Two commands for a fresh machine: `make demo` and `make test`.
# Every step is idempotent: stamps are keyed on the files that define them, so a
# second run only re-does what changed.

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.deco-stamp-$(shell cat requirements.txt setup.py | sha256sum | cut -c1-16)
# ONNX models live in the user cache ($$XDG_CACHE_HOME/deco/models), keyed by content;
# `deco models export` is itself a no-op when they are current.
MODEL_SOURCES := $(wildcard deco_tools/export/*.py) deco_tools/model_export.py deco_tools/model_quantize.py deco_core/models/registry.py deco_core/models/pipelines.py
MODELS_STAMP := $(VENV)/.deco-models-$(shell cat $(MODEL_SOURCES) | sha256sum | cut -c1-16)
# deco_msgs and the px4_msgs subset (msg_defs/*, ament_cmake) are built into the venv, keyed on their sources.
MSG_SOURCES := msg_defs/build.sh $(wildcard msg_defs/*/CMakeLists.txt msg_defs/*/package.xml msg_defs/*/msg/*.msg) requirements-build.txt
MSGS_STAMP := $(VENV)/.deco-msgs-$(shell cat $(MSG_SOURCES) | sha256sum | cut -c1-16)

.PHONY: test test-fast demo venv models msgs browser bench-covis clean

# pytest's exit code 5 ("no tests collected") is a failure, never a pass.
define run_pytest
	@set +e; $(PY) -m pytest -q $(1) tests; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing on purpose" >&2; exit 1; fi; \
	exit $$rc
endef

venv: $(STAMP)

$(STAMP): requirements.txt setup.py
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -e .
	@rm -f $(VENV)/.deco-stamp-*
	@touch $@

models: $(MODELS_STAMP)

$(MODELS_STAMP): $(STAMP) $(MODEL_SOURCES) config/deco.yaml
	$(VENV)/bin/deco models export
	$(VENV)/bin/deco models export --for-config config/deco.yaml
	@rm -f $(VENV)/.deco-models-*
	@touch $@

msgs: $(MSGS_STAMP)

$(MSGS_STAMP): $(STAMP) $(MSG_SOURCES)
	$(PY) -m pip install -q -r requirements-build.txt
	msg_defs/build.sh $(VENV)
	@rm -f $(VENV)/.deco-msgs-*
	@touch $@

# The report test opens a page in headless Chromium (Debian's package; root, as CI runs).
browser:
	@command -v chromium >/dev/null || { apt-get update -q && apt-get install -y -q chromium; } || \
	{ echo "chromium is missing and could not be installed (apt-get install chromium, as root)" >&2; exit 1; }

test: venv models msgs browser
	$(call run_pytest,)

# The tier that needs no model export, no ROS process, no browser and no scene beyond
# the small cached one (markers in pytest.ini), and no root; under 3 minutes on the
# 2-core machine.
test-fast: venv msgs
	$(call run_pytest,-m "not models and not ros and not slow and not browser")

demo: venv models msgs
	$(VENV)/bin/deco demo --out out/demo

bench-covis: venv
	$(VENV)/bin/deco bench-covis

clean:
	rm -rf $(VENV) .venv-export build *.egg-info
