# armor-mav: the SITL and the companion daemon in one image (CPU only).
#   docker build -t armor-mav .
#   docker run --rm armor-mav --help
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app

# pybullet and the rest install from wheels; torch comes from TORCH_INDEX, PyTorch's CPU index by default
# (no CUDA libraries), as scripts/setup.sh does when TORCH_INDEX is set
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY armor_mav armor_mav
COPY simulator simulator
COPY training training
RUN pip install --index-url "$TORCH_INDEX" torch==2.13.0 \
 && pip install ".[sim,train]" \
 && armor-mav --version

RUN mkdir -p /logs
ENTRYPOINT ["armor-mav"]
CMD ["--help"]
