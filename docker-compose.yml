# The stack on the vehicle: `docker compose up`, on the secure bus.
# zenohd is the router: TLS with client certificates required, and the access rules of the
# key table (config/zenoh/router-secure.json5, generated: `rca certs router-config`).
# Every rca service is a Zenoh client of it, from the one image, with its own certificate.
# Once, before the first start:  rca certs init certs/   (with --sim for the sim profile)
#   (without rca installed: docker run --rm -v "$PWD/certs:/out" rca-nav certs init /out)
# Add the simulator (no vehicle) with `docker compose --profile sim up`, the live
# Foxglove view with `--profile view` (published on the chair's 127.0.0.1:8765 only: reach it
# through `ssh -L 8765:127.0.0.1:8765 chair`, then ws://127.0.0.1:8765; it connects as the
# viewer and the app cannot publish).
# (`rca ros2`, the ROS 2 / rmw_zenoh bridge, runs on the development bus only: see README.)
# Tools on the host: rca status --certs certs/ --connect tls/127.0.0.1:7448

x-rca-service: &rca-service
  image: rca-nav:latest
  build: .
  restart: unless-stopped
  depends_on:
    - zenohd
  ipc: "service:zenohd"           # zenohd's /dev/shm: images go through shared memory
  environment:
    RCA_ZENOH_CONNECT: tls/zenohd:7448
    RCA_ZENOH_CERTS: /certs
    RCA_VEHICLE_ID: ${RCA_VEHICLE_ID:-wheelchair}
    RCA_CONFIG: /app/config/wheelchair.toml
  volumes:
    - ./config:/app/config:ro
    - ./certs:/certs:ro
    - ./models:/app/models
    - ./sessions:/app/sessions

services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["-c", "/app/config/zenoh/router-secure.json5"]
    # one /dev/shm for the stack (the services join it): a large message to a process of
    # this host is handed over in shared memory, not copied through the router's sockets
    ipc: shareable
    shm_size: 512m
    volumes:
      - ./config:/app/config:ro
      - ./certs:/certs:ro
    ports:
      - "127.0.0.1:7448:7448"     # this machine only; other machines join the compose network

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

  view:
    <<: *rca-service
    command: ["view", "--host", "0.0.0.0"]
    ports:
      - "127.0.0.1:8765:8765"     # this host only: ssh -L 8765:127.0.0.1:8765 chair, then ws://127.0.0.1:8765
    profiles: ["view"]
