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
# the trained model this repository ships (docs/results.md)
CHECKPOINT := datasets/checkpoints/default/model.pt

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
	$(VENV)/bin/tcgen shard --n 48 --shard-size 48 --resolution 320x240 --out $(DEMO_OUT)/shards
	$(VENV)/bin/tcgen inspect $(DEMO_OUT)/shards
	$(VENV)/bin/tcgen preview $(DEMO_OUT)/shards --index 0 --out $(DEMO_OUT)/preview.png
	$(VENV)/bin/tcmodel predict --shard $(DEMO_OUT)/shards/shard-000000.mcap --index 0 > $(DEMO_OUT)/prediction-0.json
	@# exit status 1: a plan was written but cannot be executed (its problems say why)
	for i in 0 1 2 3; do $(VENV)/bin/tcrobot plan --shard $(DEMO_OUT)/shards --index $$i \
		--out $(DEMO_OUT)/plan-$$i.json --picture $(DEMO_OUT)/plan-$$i.png || test $$? -eq 1; done
	@echo "demo: 48 samples in $(DEMO_OUT)/shards; sample 0 drawn in $(DEMO_OUT)/preview.png;"
	@echo "      the shipped model's plans for samples 0-3 in $(DEMO_OUT)/plan-*.png;"
	@echo "      now every sample planned, built in pybullet and drawn beside its reference in $(DEMO_OUT)/built/:"
	$(VENV)/bin/tcrobot sim --ckpt $(CHECKPOINT) --oracle --shards $(DEMO_OUT)/shards \
		--out $(DEMO_OUT)/sim.json --workers 2 --pictures $(DEMO_OUT)/built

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
	$(if $(wildcard bench/web_speed.py),$(PY) bench/web_speed.py)

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
