# queryocc training image: CUDA PyTorch base, the project installed, queryocc-cli as entry point.
# Build and run through `make docker-train CONFIG=... DATA=... OUT=...` (README.md, "Operations" > "Docker").
#
# torch/torchvision come from the base image (pick one whose CUDA matches the host driver:
# `make docker-build BASE_IMAGE=pytorch/pytorch:<version>-cuda<x>-cudnn9-runtime`). The other
# dependencies are generated from pyproject.toml (docker/requirements.py) and installed under a
# constraints file that pins the base image's torch, and the project itself goes in with
# --no-deps, so pip never replaces the CUDA torch with pyproject's CPU pin.
ARG BASE_IMAGE=pytorch/pytorch:2.9.1-cuda12.8-cudnn9-runtime
FROM ${BASE_IMAGE}

ENV PIP_NO_CACHE_DIR=1 WANDB_MODE=offline HF_HUB_OFFLINE=1 PYTHONUNBUFFERED=1
WORKDIR /workspace/queryocc

# dependencies first (a layer that survives source edits)
COPY pyproject.toml README.md ./
COPY docker/requirements.py docker/requirements.py
RUN python docker/requirements.py pyproject.toml > /tmp/requirements.txt && \
    python -c "import torch, torchvision; print(f'torch=={torch.__version__}'); print(f'torchvision=={torchvision.__version__}')" > /tmp/constraints.txt && \
    pip install -c /tmp/constraints.txt -r /tmp/requirements.txt && \
    python -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda)"

COPY src ./src
COPY configs ./configs
RUN pip install --no-deps -e . && queryocc-cli --help > /dev/null

# configs use paths relative to this folder: data/ is mounted read-only, outputs/ writable
VOLUME ["/workspace/queryocc/data", "/workspace/queryocc/outputs"]
ENTRYPOINT ["queryocc-cli"]
CMD ["--help"]
