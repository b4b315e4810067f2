# queryocc — every set-up step a fresh machine needs. `make test` and `make demo` create the
# virtualenv when it is missing.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export WANDB_MODE ?= offline
export HF_HUB_OFFLINE ?= 1

# docker-train settings (see README "Docker")
IMAGE ?= queryocc:latest
CONFIG ?= configs/queryocc.yaml
DATA ?= $(CURDIR)/data
OUT ?= $(CURDIR)/outputs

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
	$(BIN)/python -m queryocc_pl.cli.demo --config configs/demo.yaml --data data/simtown

docker-build:
	docker build -f docker/Dockerfile -t $(IMAGE) .

docker-train: docker-build
	docker run --rm --gpus all --shm-size 16g \
		-v $(DATA):/data:ro -v $(OUT):/outputs \
		$(IMAGE) fit --config $(CONFIG) --trainer.default_root_dir /outputs

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
