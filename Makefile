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
	VENV=$(VENV) bash tests/vcan/run_in_vm.sh

test: lint unit vcan-test

bench: $(STAMP)
	$(VENV)/bin/quadgw bench solver --json
	$(VENV)/bin/quadgw bench sim --json
	$(VENV)/bin/quadgw bench latency --json

clean:
	rm -rf $(VENV) out .mypy_cache .ruff_cache .pytest_cache
