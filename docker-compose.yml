# The stack on the vehicle: `docker compose up`.
# zenohd is the router; every rca service is a Zenoh client of it, from the one image.
# Add the simulator (no vehicle) with `docker compose --profile sim up`.

x-rca-service: &rca-service
  image: rca-nav:latest
  build: .
  restart: unless-stopped
  depends_on:
    - zenohd
  environment:
    RCA_ZENOH_CONNECT: tcp/zenohd:7447
    RCA_VEHICLE_ID: ${RCA_VEHICLE_ID:-wheelchair}
    RCA_CONFIG: /app/config/wheelchair.toml
  volumes:
    - ./config:/app/config:ro
    - ./models:/app/models
    - ./sessions:/app/sessions

services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"

  estimator:
    <<: *rca-service
    command: ["estimator"]

  terrain:
    <<: *rca-service
    # models/rca.onnx (shipped, or your own: rca train all); swap live with `rca backend`
    command: ["terrain", "--backend", "rca"]

  planner:
    <<: *rca-service
    command: ["planner"]

  recorder:
    <<: *rca-service
    command: ["recorder", "--out", "/app/sessions"]

  sim:
    <<: *rca-service
    command: ["sim", "--scenario", "scene1_curb_ramp"]
    profiles: ["sim"]
