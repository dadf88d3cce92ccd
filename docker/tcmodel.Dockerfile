# TC-GRCNN training and evaluation on a CUDA GPU (or several, with torchrun).
#
#   docker build -f docker/tcmodel.Dockerfile -t tcmodel .
#   docker run --gpus all -v $PWD/data:/data tcmodel \
#       tcmodel train --shards '/data/train/*.mcap' --val '/data/val/*.mcap' \
#                     --out /data/runs/paper --preset paper --steps 120000 --batch-size 4
#   docker run --gpus all --ipc=host -v $PWD/data:/data tcmodel \
#       torchrun --nproc-per-node 4 -m tcmodel.cli train --shards '/data/train/*.mcap' \
#                --out /data/runs/paper-ddp --preset paper --steps 30000 --batch-size 4
#
# The base image brings CUDA, cuDNN, NCCL and a matching torch/torchvision; tcmodel asks for
# torch>=2.4, so pip keeps the image's build instead of fetching another.
FROM pytorch/pytorch:2.5.1-cuda12.4-cudnn9-runtime

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    MPLBACKEND=Agg

# opencv (a tcgen dependency) needs these at import time even when headless
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/tc
COPY packages/tcgen packages/tcgen
COPY packages/tcmodel packages/tcmodel
RUN pip install ./packages/tcgen ./packages/tcmodel \
    && python -c "import torch, tcmodel; print('tcmodel', tcmodel.__version__, 'torch', torch.__version__)"

WORKDIR /data
ENTRYPOINT []
CMD ["tcmodel", "--help"]
