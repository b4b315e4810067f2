# queryocc — every set-up step a fresh machine needs. `make test` and `make demo` create the
# virtualenv when it is missing.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export WANDB_MODE ?= offline
export HF_HUB_OFFLINE ?= 1

# docker-train settings (README.md, "Operations" > "Docker"); DATA and OUT are host folders, mounted at
# the image's data/ (read-only) and outputs/, so the configs' relative paths hold inside.
IMAGE ?= queryocc:latest
BASE_IMAGE ?= pytorch/pytorch:2.9.1-cuda12.8-cudnn9-runtime
CONFIG ?= configs/queryocc.yaml
DATA ?= $(CURDIR)/data
OUT ?= $(CURDIR)/outputs
ARGS ?=

.PHONY: install test lint format demo docker-build docker-train clean

$(BIN)/queryocc-cli: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

install: $(BIN)/queryocc-cli  ## create .venv and install the project editable with dev extras

test: install  ## lint and run the test suite
	$(BIN)/ruff check src tests
	$(BIN)/ruff format --check src tests
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

lint: install
	$(BIN)/ruff check src tests
	$(BIN)/ruff format --check src tests

format: install
	$(BIN)/ruff format src tests
	$(BIN)/ruff check --fix src tests

demo: install  ## generate simtown if missing (cached), train on CPU, test the best checkpoint
	$(BIN)/python -m simtown.demo --config configs/demo.yaml --data data/simtown

docker-build:  ## build the training image (torch from BASE_IMAGE, the rest from pyproject)
	docker build -f docker/Dockerfile --build-arg BASE_IMAGE=$(BASE_IMAGE) -t $(IMAGE) .

docker-train: docker-build  ## make docker-train CONFIG=configs/x.yaml DATA=/data OUT=/out [ARGS=...]
	mkdir -p $(OUT)
	docker run --rm --gpus all --ipc=host --shm-size 16g -e WANDB_MODE -e WANDB_API_KEY \
		-v $(abspath $(DATA)):/workspace/queryocc/data:ro \
		-v $(abspath $(OUT)):/workspace/queryocc/outputs \
		$(IMAGE) fit --config $(CONFIG) $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
