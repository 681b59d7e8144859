# Two commands on a fresh machine: `make demo` and `make test`. Each installs what it needs.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: install demo test lint unit vcan-deps vcan-test bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/quadgw demo

lint: $(STAMP)
	$(VENV)/bin/ruff check gateway nmpc sim dbc tests
	$(VENV)/bin/mypy

unit: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

vcan-deps: $(STAMP)
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -q qemu-system-x86 linux-image-amd64 busybox-static can-utils iproute2 >/dev/null \
	  || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q qemu-system-x86 linux-image-amd64 busybox-static can-utils iproute2 >/dev/null; }; \
	fi
	$(PY) -m pip install --quiet virtme-ng

vcan-test: vcan-deps
	VENV=$(VENV) QUADGW_VCAN_OPTIONAL=1 bash tests/vcan/run_in_vm.sh

# The safety path (receive checks, state machine, torque limiter): branch coverage held at
# 100 %, and mutation testing in a scratch copy under out/ (mutmut 2 rewrites the files it
# mutates in place, so it never runs on the working tree). See tests/safety/MUTATION.md.
SAFETY_SRC := gateway/common/e2e.py,gateway/common/codec.py,gateway/common/messages.py,gateway/safety.py,gateway/store.py,gateway/plausibility.py
SAFETY_TESTS := tests/safety tests/test_codec.py tests/gateway/test_safety.py
MUT_DIR := out/mutation

.PHONY: coverage mutation

coverage: $(STAMP)
	$(PY) -m coverage run --branch -m pytest $(SAFETY_TESTS) -q
	$(PY) -m coverage report --fail-under=100 --show-missing --include=$(SAFETY_SRC)

mutation: $(STAMP)
	rm -rf $(MUT_DIR) && mkdir -p $(MUT_DIR)
	tar --exclude=__pycache__ -cf - pyproject.toml dbc gateway nmpc sim tests | tar -xf - -C $(MUT_DIR)
	cd $(MUT_DIR) && { $(abspath $(VENV))/bin/mutmut run --paths-to-mutate $(SAFETY_SRC) \
	  --tests-dir tests/safety --simple-output --no-progress \
	  --runner '$(abspath $(PY)) -m pytest -x -q -p no:cacheprovider --hypothesis-profile=quadgw-mutation $(SAFETY_TESTS)'; \
	  rc=$$?; $(abspath $(PY)) tests/safety/mutation_report.py .mutmut-cache $(abspath $(VENV))/bin/mutmut; \
	  test $$((rc & 1)) -eq 0; }

test: lint unit coverage vcan-test

bench: $(STAMP)
	$(VENV)/bin/quadgw bench solver --json
	$(VENV)/bin/quadgw bench sim --json
	$(VENV)/bin/quadgw bench latency --json

clean:
	rm -rf $(VENV) out .mypy_cache .ruff_cache .pytest_cache
