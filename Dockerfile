# skyseg-edge: one UAV process per container (`skyseg-edge leader`, `skyseg-edge follower --id N`).
#
#   docker build -t skyseg-edge:0.1.0 .
#   docker compose -f deploy/docker-compose.yml up --build --exit-code-from leader
#
# The image holds the package and its shipped checkpoints (skyseg_edge/weights/*.pt: train them
# first with `skyseg-edge train leader` and `skyseg-edge train follower`, or the build stops).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# The CPU build of torch from PyTorch's own index, before the package: PyPI's default torch
# wheel for Linux pulls the CUDA libraries (several GB) that a CPU-only node never uses.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /opt/skyseg-edge
COPY pyproject.toml README.md ./
COPY skyseg_edge ./skyseg_edge
# The source tree goes once installed; the check then imports the installed package, so it
# sees what package-data shipped.
RUN pip install . \
    && cd / && rm -rf /opt/skyseg-edge \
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
