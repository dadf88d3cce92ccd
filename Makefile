# Two commands on a fresh machine: `make demo` and `make test`. Everything else is here for developers.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
# Packages in import order; each one present under packages/ is installed editable with its test extra.
PACKAGES := $(foreach p,tcgen tcmodel tcrobot,$(if $(wildcard packages/$(p)/pyproject.toml),$(p)))
STAMP := $(VENV)/.installed
DEMO_OUT ?= out/demo

.PHONY: setup test lint demo bench sample-shard clean

setup: $(STAMP)

$(STAMP): $(foreach p,$(PACKAGES),packages/$(p)/pyproject.toml) Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet $(foreach p,$(PACKAGES),-e "packages/$(p)[test]")
	touch $@

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

demo: $(STAMP)
	$(VENV)/bin/tcgen preview --seed 0 --index 0 --out $(DEMO_OUT)/preview.png
	@echo "wrote $(DEMO_OUT)/preview.png"

bench: $(STAMP)
	$(PY) bench/gen_sample.py

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
