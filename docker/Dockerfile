# queryocc training image: CUDA PyTorch base, the project installed, queryocc-cli as entry point.
# Build and run through `make docker-train CONFIG=... DATA=... OUT=...` (see README).
FROM pytorch/pytorch:2.9.1-cuda12.8-cudnn9-runtime

ENV PIP_NO_CACHE_DIR=1 WANDB_MODE=offline PYTHONUNBUFFERED=1
WORKDIR /workspace/queryocc
COPY pyproject.toml README.md ./
COPY src ./src
COPY configs ./configs
# The base image already ships torch/torchvision; do not let pip replace them.
RUN pip install --no-deps -e . && \
    pip install "timm>=1.0.20" "lightning>=2.5,<3" "torchmetrics>=1.4" "jsonargparse[signatures]>=4.35" \
        tensorboard wandb jaxtyping tqdm rich "numpy>=1.24,<2" nuscenes-devkit==1.2.0 \
        "opencv-python-headless>=4.8,<4.12" "pyarrow>=15,<26" av2==0.3.6 pillow pyyaml
ENTRYPOINT ["queryocc-cli"]
CMD ["--help"]
