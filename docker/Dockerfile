# syntax=docker/dockerfile:1
#
# One image per trustnav service, all from this file (docker/compose.yaml sets the arguments).
# Build context: the repository root, with BuildKit (the default of Docker 23+ and `docker compose`).
#
# The steps are scripts/setup.sh's, in its order: Debian packages, a virtual environment, torch
# first (only in the images that run it), then the trustnav packages the service needs; an image
# gets only those, so the gateway's has no torch and no open3d.
#
#   BASE_IMAGE       python:3.11-slim, or a CUDA base for reliability and planner
#   DEBIAN_PACKAGES  system libraries the packages load (open3d: libusb-1.0-0 and GL/EGL/X11)
#   TORCH_SPEC       empty: no torch; else as TRUSTNAV_TORCH_SPEC in setup.sh (torch==2.13.0)
#   TORCH_INDEX_URL  as TRUSTNAV_TORCH_INDEX_URL in setup.sh: PyTorch's wheel index for a chosen
#                    CUDA version; empty: PyPI's Linux wheel, which is PyTorch's default CUDA build
#   PACKAGES         package directories, pip extras allowed (services/camera[realsense])
#   SERVICES         `trustnav service NAME` entry points that must load in the finished image
#   IMPORTS          modules that must import there (catches a missing Debian library at build)
#   FORBID           modules the image must not contain
#   ZENOH_VERSION    eclipse-zenoh, pinned to the router image's version
#   CONSTRAINTS      constraints.txt (the versions setup.sh installs); empty: unpinned

ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ARG DEBIAN_PACKAGES=""
ARG TORCH_SPEC=""
ARG TORCH_INDEX_URL=""
ARG PACKAGES="schemas ."
ARG SERVICES=""
ARG IMPORTS=""
ARG FORBID=""
ARG ZENOH_VERSION=1.10.2
# the pinned versions of setup.sh (constraints.txt); empty: whatever pip resolves
ARG CONSTRAINTS=constraints.txt

ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    VIRTUAL_ENV=/opt/trustnav/venv \
    PATH=/opt/trustnav/venv/bin:$PATH

# 1. Debian packages, and a Python where the base has none (the CUDA bases are plain Ubuntu).
RUN set -eux; \
    packages="$DEBIAN_PACKAGES"; \
    command -v python3 >/dev/null || packages="$packages python3 python3-venv"; \
    if [ -n "${packages# }" ]; then \
      apt-get update; \
      DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $packages; \
      rm -rf /var/lib/apt/lists/*; \
    fi

# 2. The virtual environment.
RUN python3 -m venv "$VIRTUAL_ENV" && python -m pip install -q --upgrade pip

# 3. torch first, so nothing below pulls a different (multi-GB) build as a dependency.
RUN set -eux; \
    if [ -n "$TORCH_SPEC" ]; then \
      if [ -n "$TORCH_INDEX_URL" ]; then \
        pip install -q "$TORCH_SPEC" --index-url "$TORCH_INDEX_URL"; \
      else \
        pip install -q "$TORCH_SPEC"; \
      fi; \
    fi

# 4. The service's packages, non-editable (the image keeps no source tree), in one pip call as
#    setup.sh does so their local dependencies resolve to each other; then check the result.
RUN --mount=type=bind,target=/src,rw set -euxf; \
    cd /src; \
    targets=""; \
    for p in $PACKAGES; do targets="$targets ./$p"; done; \
    pip install -q ${CONSTRAINTS:+-c "$CONSTRAINTS"} $targets "eclipse-zenoh==$ZENOH_VERSION"; \
    for module in $FORBID; do \
      if python -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('$module') is None)"; then \
        echo "image check: $module must not be installed in this image" >&2; exit 1; \
      fi; \
    done; \
    for module in $IMPORTS; do python -c "import $module"; done; \
    python -c "import sys; from importlib.metadata import entry_points as eps; \
found = {e.name: e for e in eps(group='trustnav.services')}; \
missing = [s for s in sys.argv[1:] if s not in found]; \
sys.exit(f'services not installed: {missing}') if missing else [found[s].load() for s in sys.argv[1:]]" \
      $SERVICES; \
    trustnav --help >/dev/null

WORKDIR /opt/trustnav
CMD ["trustnav", "--help"]
