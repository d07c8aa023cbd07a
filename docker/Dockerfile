# Container for the guidewire navigation workspace: Debian 12, Python 3.11, ROS 2 Jazzy from PyPI wheels.
# Build from the repository root:  docker build -f docker/Dockerfile -t gwnav .
# Default command: the test suite (bash scripts/test.sh). See docker/README.md.
FROM python:3.11-slim-bookworm

# torch only: the CPU build from this extra index (190 MB wheel) instead of PyPI's CUDA build (530 MB + nvidia-* wheels).
# If the index is unreachable pip falls back to PyPI (works, just big). Empty: PyPI only.
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV TORCH_INDEX_URL=${TORCH_INDEX_URL} \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1

WORKDIR /opt/gwnav

# Layer 1: pinned dependencies only (rebuilt when requirements or the setup script change).
COPY requirements.txt requirements-nodeps.txt ./
COPY scripts/setup.sh scripts/setup.sh
RUN bash scripts/setup.sh --deps-only

# Layer 2: the workspace, installed editable into the same venv (fast: dependencies are satisfied).
COPY . .
RUN bash scripts/setup.sh

ENV PATH=/opt/gwnav/.venv/bin:${PATH}
CMD ["bash", "scripts/test.sh"]
