# Two commands on a fresh machine: `make demo` and `make test`. Everything else is here for developers.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
# Packages in import order; each one present under packages/ is installed editable with its test extra.
PACKAGES := $(foreach p,tcgen tcmodel tcrobot,$(if $(wildcard packages/$(p)/pyproject.toml),$(p)))
STAMP := $(VENV)/.installed
# pip takes these two from this machine's disk; any other torch would be a multi-GB download
TORCH := torch==2.14.1 torchvision==0.29.1
EXTRAS_tcgen := test
EXTRAS_tcmodel := test
EXTRAS_tcrobot := test
DEMO_OUT ?= out/demo

.PHONY: setup test lint demo bench sample-shard clean

setup: $(STAMP)

$(STAMP): $(foreach p,$(PACKAGES),packages/$(p)/pyproject.toml) Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(if $(filter tcmodel,$(PACKAGES)),$(PIP) install --quiet $(TORCH))
	$(PIP) install --quiet $(foreach p,$(PACKAGES),-e "packages/$(p)[$(EXTRAS_$(p))]")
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
	$(if $(wildcard bench/gen_throughput.py),$(PY) bench/gen_throughput.py)
	$(if $(wildcard bench/model_speed.py),$(PY) bench/model_speed.py)
	$(if $(wildcard bench/plan_speed.py),$(PY) bench/plan_speed.py)

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
