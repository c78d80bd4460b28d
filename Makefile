# Two commands do all the set-up on a fresh machine with Python >= 3.11: `make demo` and `make test`.
# PYTHON: the first of python3.13, python3.12, python3.11, python3 on PATH that is >= 3.11
# (or pass one: make test PYTHON=/opt/py/bin/python3.12).
PYTHON ?= $(shell for p in python3.13 python3.12 python3.11 python3; do \
	command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null \
	&& { echo $$p; break; }; done)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEVSTAMP := $(VENV)/.installed-dev
DEMO_OUT ?= demo_out

.PHONY: demo test test-mcap-min lint bench fuzz clean

$(PY):
	@test -n "$(PYTHON)" && command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: no Python >= 3.11 found on PATH (tried python3.13, python3.12, python3.11, python3); pass PYTHON=..."; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q -e .
	@touch $@

$(DEVSTAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@ $(STAMP)

demo: $(STAMP)
	bash scripts/demo.sh $(VENV) $(DEMO_OUT)

test: $(DEVSTAMP)
	$(VENV)/bin/ruff check ctxlog converters viewers tests bench
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy
	$(PY) -m pytest

# tests/log and tests/converters once more in a throwaway venv with the lowest mcap versions
# that pyproject allows (the `mcap...>=X` lower bounds), as .ci/run does after `make test`
MCAP_MIN_VENV := .venv-mcap-min
test-mcap-min: $(PY)
	rm -rf $(MCAP_MIN_VENV)
	$(PY) -m venv $(MCAP_MIN_VENV)
	$(PY) -c 'import re, tomllib; deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]; print("\n".join(re.sub(r">=([^,]+).*", r"==\1", d) for d in deps if d.startswith("mcap")))' > $(MCAP_MIN_VENV)/constraints.txt
	cat $(MCAP_MIN_VENV)/constraints.txt
	$(MCAP_MIN_VENV)/bin/pip install -q -e . pytest hypothesis -c $(MCAP_MIN_VENV)/constraints.txt
	$(MCAP_MIN_VENV)/bin/python -m pytest tests/log tests/converters -p no:cacheprovider
	rm -rf $(MCAP_MIN_VENV)

# the damaged-input fuzz suite with its long profile (make test runs the short one);
# FUZZ_STATS=file.json writes the outcome counts per target (docs/damaged-input.md)
fuzz: $(DEVSTAMP)
	CTXLOG_FUZZ=long CTXLOG_FUZZ_STATS=$(or $(FUZZ_STATS),fuzz_stats.json) $(PY) -m pytest tests/damaged/test_fuzz.py -q

bench: $(STAMP)
	for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(MCAP_MIN_VENV) $(DEMO_OUT) .pytest_cache
