# queryocc training image: CUDA PyTorch base, the project installed, queryocc-cli as entry point.
# Build and run through `make docker-train CONFIG=... DATA=... OUT=...` (docs/operations.md, "Docker").
#
# torch/torchvision come from the base image (pick one whose CUDA matches the host driver:
# `make docker-build BASE_IMAGE=pytorch/pytorch:<version>-cuda<x>-cudnn9-runtime`; a torch other
# than docker/base-image.txt's needs `make lock` first). Everything else is installed from
# docker/requirements.lock, pyproject's dependencies with every transitive one pinned (`make lock`,
# docker/lock.py), with --no-deps: the lock holds neither torch nor what only torch needs (CUDA
# libraries, triton), so pip never replaces the CUDA torch; `pip check` then proves the result
# consistent, the base image's torch included. av2 is the headless build of av2 0.3.6 that
# docker/av2_headless.py makes from PyPI's wheel (pyproject.toml says why): one OpenCV, headless.
ARG BASE_IMAGE=pytorch/pytorch:2.9.1-cuda12.8-cudnn9-runtime
FROM ${BASE_IMAGE}

ENV PIP_NO_CACHE_DIR=1 WANDB_MODE=offline HF_HUB_OFFLINE=1 PYTHONUNBUFFERED=1
WORKDIR /workspace/queryocc

# dependencies first (a layer that survives source edits)
COPY docker/av2_headless.py docker/base-image.txt docker/image_check.py docker/requirements.lock docker/
RUN python docker/image_check.py base && \
    python docker/av2_headless.py /tmp/wheels && \
    pip install --no-deps --find-links /tmp/wheels -r docker/requirements.lock && \
    pip check && \
    python docker/image_check.py installed && \
    rm -rf /tmp/wheels

COPY pyproject.toml README.md ./
COPY src ./src
COPY configs ./configs
RUN pip install --no-deps -e . && pip check && queryocc-cli --help > /dev/null

# configs use paths relative to this folder: data/ is mounted read-only, outputs/ writable
VOLUME ["/workspace/queryocc/data", "/workspace/queryocc/outputs"]
ENTRYPOINT ["queryocc-cli"]
CMD ["--help"]
