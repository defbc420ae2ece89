# One image for every service of the stack: `docker run rca-nav <command>` runs `rca <command>`.
FROM python:3.11-slim

WORKDIR /app
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1

COPY pyproject.toml README.md ./
COPY shared ./shared
COPY learning ./learning
COPY services ./services
COPY training ./training
COPY evaluation ./evaluation
# EXTRAS="[train]" adds torch for rca adapt (compose's adapt profile); a CPU-only torch
# comes with --build-arg PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG EXTRAS=""
ARG PIP_EXTRA_INDEX_URL=""
RUN pip install ".${EXTRAS}"

COPY config ./config
COPY scenarios ./scenarios
COPY models ./models
# the services run as a user, not root (compose sets it to the owner of certs/, RCA_UID);
# by number, so the image needs no account for it.  The interpreter may lock memory (zenoh
# locks its shared-memory pages): CAP_IPC_LOCK as a permitted file capability, no effective
# bit, so a container without `cap_add: [IPC_LOCK]` runs it all the same, without the
# capability (shared/capabilities.py makes it effective where it was given).
RUN mkdir -p /app/sessions /app/models/adapted && chown 1000:1000 /app/sessions /app/models/adapted \
    && python -c "import os, struct, sys; os.setxattr(os.path.realpath(sys.executable), \
'security.capability', struct.pack('<5I', 0x02000000, 1 << 14, 0, 0, 0))"
USER 1000:1000
ENV HOME=/tmp

# the services find the router through the environment (see docker-compose.yml)
ENV RCA_ZENOH_CONNECT=tcp/zenohd:7447 \
    RCA_CONFIG=/app/config/wheelchair.toml

ENTRYPOINT ["rca"]
CMD ["--help"]
