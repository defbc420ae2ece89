# The stack on the vehicle: `docker compose up`, on the secure bus.
# zenohd is the router: TLS with client certificates required, and the access rules of the
# key table (config/zenoh/router-secure.json5, generated: `rca certs router-config`).
# Every rca service is a Zenoh client of it, from the one image, with its own certificate.
# Once, before the first start, as the user the services run as (RCA_UID, RCA_GID: default
# 1000, e.g. export RCA_UID=$(id -u) RCA_GID=$(id -g)):
#   rca certs init certs/   (with --sim for the sim profile);  mkdir -p sessions models/adapted
#   (without rca installed: docker run --rm -v "$PWD/certs:/out" rca-nav certs init /out)
# Each container is handed its own certificate folder only (certs/<vehicle>/<identity>/:
# its certificate, its key, the CA's certificate); certs/ca/, the CA's key, is mounted nowhere.
# Another vehicle id (RCA_VEHICLE_ID): rca certs issue certs/ --vehicle ID, then regenerate
# the router config (rca certs router-config /certs --unchecked --vehicle ID ...).
# Add the simulator (no vehicle) with `docker compose --profile sim up`, the live
# Foxglove view with `--profile view` (published on the chair's 127.0.0.1:8765 only: reach it
# through `ssh -L 8765:127.0.0.1:8765 chair`, then ws://127.0.0.1:8765; it connects as the
# viewer and the app cannot publish).
# On a real chair, `--profile vehicle`: rca drivers reads the robot's ROS 2 sensors (camera,
# IMU, lidar, odometry, TF; topics and mounts in config/wheelchair.toml's [ros2]) and rca base
# commands its base controller (TwistStamped on /cmd_vel); connect the robot's rmw_zenohd to
# this zenohd (its `connect` endpoint tls/<chair>:7448) with the `drivers` certificate
# (certs/<vehicle>/drivers/), one of the identities with rules on ROS domain 0's keys.
# ROS 2 (rmw_zenoh) with `--profile ros2`: the bridge connects as `ros2`, the one identity
# with rules on ROS domain 0's keys; a ROS machine's router joins with that certificate.
# Learning on the vehicle with `--profile adapt`: rca adapt, from an image with torch
# (rca-nav-train, built with EXTRAS=[train]); it writes the models it learns into
# models/adapted/ (the one folder it may write) and hands them to the terrain service by name.
# Tools on the host: rca status --certs certs/ --connect tls/127.0.0.1:7448

x-rca-service: &rca-service
  image: rca-nav:latest
  build: .
  restart: unless-stopped
  # not root: the user who owns certs/ (each folder 0700, each key 0600, readable by them
  # alone), e.g. RCA_UID=$(id -u) RCA_GID=$(id -g) docker compose up
  user: "${RCA_UID:-1000}:${RCA_GID:-1000}"
  depends_on:
    - zenohd
  ipc: "service:zenohd"           # zenohd's /dev/shm: images go through shared memory
  cap_add: [IPC_LOCK]             # zenoh locks its shared-memory pool's pages (the default
                                  #   memlock limit, 8 MB, is below the 64 MB pool): the
                                  #   image's python may take it as a user (Dockerfile)
  environment:
    RCA_ZENOH_CONNECT: tls/zenohd:7448
    RCA_ZENOH_CERTS: /certs
    RCA_VEHICLE_ID: ${RCA_VEHICLE_ID:-wheelchair}
    RCA_CONFIG: /app/config/wheelchair.toml

services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["-c", "/app/config/zenoh/router-secure.json5"]
    # one /dev/shm for the stack (the services join it): a large message to a process of
    # this host is handed over in shared memory, not copied through the router's sockets
    ipc: shareable
    shm_size: 512m
    cap_add: [IPC_LOCK]
    volumes:
      - ./config:/app/config:ro
      - ./certs/router:/certs:ro
    ports:
      - "127.0.0.1:7448:7448"     # this machine only; other machines join the compose network

  estimator:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/estimator:/certs:ro
    command: ["estimator"]

  terrain:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/terrain:/certs:ro
      - ./models:/app/models:ro
    # models/rca.onnx (shipped, or your own: rca train all); swap live with `rca backend`
    command: ["terrain", "--backend", "rca"]

  adapt:
    <<: *rca-service
    image: rca-nav-train:latest
    build:
      context: .
      args:
        EXTRAS: "[train]"
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/adapt:/certs:ro
      - ./models:/app/models:ro
      - ./models/adapted:/app/models/adapted
    command: ["adapt"]
    profiles: ["adapt"]

  planner:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/planner:/certs:ro
    command: ["planner"]

  recorder:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/recorder:/certs:ro
      - ./sessions:/app/sessions
    command: ["recorder", "--out", "/app/sessions"]

  sim:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/sim:/certs:ro
    command: ["sim", "--scenario", "scene1_curb_ramp"]
    profiles: ["sim"]

  drivers:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/drivers:/certs:ro
    command: ["drivers", "--domain", "0"]
    profiles: ["vehicle"]

  base:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/base:/certs:ro
    command: ["base", "--motor", "ros2", "--domain", "0"]
    profiles: ["vehicle"]

  ros2:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/ros2:/certs:ro
    command: ["ros2", "--domain", "0"]
    profiles: ["ros2"]

  view:
    <<: *rca-service
    volumes:
      - ./config:/app/config:ro
      - ./certs/${RCA_VEHICLE_ID:-wheelchair}/viewer:/certs:ro
    command: ["view", "--host", "0.0.0.0"]
    ports:
      - "127.0.0.1:8765:8765"     # this host only: ssh -L 8765:127.0.0.1:8765 chair, then ws://127.0.0.1:8765
    profiles: ["view"]
