# skyseg-edge: one UAV process per container (`skyseg-edge leader`, `skyseg-edge follower --id N`).
#
#   docker build -t skyseg-edge:0.1.0 .
#   docker compose -f deploy/docker-compose.yml up --build --exit-code-from leader
#
# Offline (no registry, no index): `skyseg-edge deploy image --offline` makes the wheelhouse in
# deploy/wheels/ and a Debian base image, then builds this file with
#   --build-arg BASE_IMAGE=localhost/skyseg-base:bookworm --build-arg WHEELS=wheelhouse --network=none
#
# The image holds the package and its shipped checkpoints (skyseg_edge/weights/*.pt: train them
# first with `skyseg-edge train leader` and `skyseg-edge train follower`, or the build stops).

# Any image with Python 3.11 as `python3` and its venv module: the public slim image, or a
# Debian bookworm made with debootstrap (docs/deployment.md).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# Where the wheels come from: `index` (PyPI, and PyTorch's CPU index for torch) or `wheelhouse`
# (deploy/wheels/ of the build context, nothing from the network).
ARG WHEELS=index
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/skyseg-edge/bin:$PATH

# A virtual environment, so the same steps work on the slim image and on Debian's own Python
# (which refuses system-wide pip installs).
RUN python3 -m venv /opt/skyseg-edge

# The CPU build of torch first: PyPI's default torch wheel for Linux pulls the CUDA libraries
# (several GB) that a CPU-only node never uses. The wheelhouse is mounted, not copied, so its
# wheels add no layer to the image.
WORKDIR /build
COPY pyproject.toml README.md ./
COPY skyseg_edge ./skyseg_edge
RUN --mount=type=bind,source=deploy/wheels,target=/wheels \
    case "$WHEELS" in \
      index) pip install torch==2.13.0 --index-url "$TORCH_INDEX" && pip install . ;; \
      wheelhouse) pip install --no-index --find-links /wheels torch==2.13.0 skyseg-edge==0.1.0 ;; \
      *) echo "WHEELS must be index or wheelhouse, not $WHEELS" >&2; exit 2 ;; \
    esac \
    && cd / && rm -rf /build \
    && python -c "from skyseg_edge.models import DEFAULT_WEIGHTS as w; \
missing = [str(p) for p in (w['leader'], w['follower']) if not p.exists()]; \
assert not missing, f'shipped checkpoints missing: {missing}; train them before building'"

# An unprivileged user; /results is where compose mounts the results volume (a new volume
# takes this directory's owner).
RUN useradd --system --uid 10001 --create-home skyseg \
    && mkdir /results && chown skyseg /results
USER skyseg
WORKDIR /home/skyseg

# Healthy while the node's Zenoh session accepts connections on its listen endpoints
# (SKYSEG_ZENOH_LISTEN, else the SKYSEG_ZENOH_CONFIG file's).
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 \
    CMD ["skyseg-edge", "deploy", "health"]

ENTRYPOINT ["skyseg-edge"]
CMD ["--help"]
