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
EXTRAS_tcgen := test,ray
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
	$(VENV)/bin/tcgen shard --n 24 --shard-size 12 --out $(DEMO_OUT)/shards
	$(VENV)/bin/tcgen inspect $(DEMO_OUT)/shards
	$(VENV)/bin/tcgen preview $(DEMO_OUT)/shards --index 0 --out $(DEMO_OUT)/preview.png
	@echo "demo: 24 samples in $(DEMO_OUT)/shards, sample 0 drawn in $(DEMO_OUT)/preview.png"

# the small shard under datasets/samples that the docs and quick tries use
sample-shard: $(STAMP)
	rm -rf datasets/samples/kinect-320x240
	$(VENV)/bin/tcgen shard --n 20 --resolution 320x240 --shard-size 20 --seed 0 \
		--out datasets/samples/kinect-320x240 --quiet

bench: $(STAMP)
	$(PY) bench/gen_sample.py
	$(if $(wildcard bench/gen_throughput.py),$(PY) bench/gen_throughput.py)
	$(if $(wildcard bench/model_speed.py),$(PY) bench/model_speed.py)
	$(if $(wildcard bench/plan_speed.py),$(PY) bench/plan_speed.py)

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
