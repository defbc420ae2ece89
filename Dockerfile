# One image for every service of the stack: `docker run rca-nav <command>` runs `rca <command>`.
FROM python:3.11-slim

WORKDIR /app
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1

COPY pyproject.toml README.md ./
COPY shared ./shared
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
RUN mkdir -p /app/sessions

# the services find the router through the environment (see docker-compose.yml)
ENV RCA_ZENOH_CONNECT=tcp/zenohd:7447 \
    RCA_CONFIG=/app/config/wheelchair.toml

ENTRYPOINT ["rca"]
CMD ["--help"]
