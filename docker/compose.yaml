# trustnav as containers: one image per service, host networking, one zenoh router.
#
#   GPU host (router, reliability, mapping, planner, recorder):
#     docker compose -f docker/compose.yaml up -d
#   companion computer on the vehicle (gateway, RealSense), pointing at the GPU host's router:
#     TRUSTNAV_ROUTER_HOST=10.0.0.2 docker compose -f docker/compose.yaml --profile vehicle \
#       up -d vehicle_gateway realsense_camera
#   simulated vehicle and camera on the GPU host instead of a real one:
#     docker compose -f docker/compose.yaml --profile sim up -d
#
# Settings reach the services as TRUSTNAV_* environment variables (see each service's settings);
# the ones listed without a value below are passed through from the shell when set.
# See docs/DEPLOY.md.

x-bus: &bus
  TRUSTNAV_BUS_CONNECT: '["tcp/${TRUSTNAV_ROUTER_HOST:-127.0.0.1}:7447"]'
  TRUSTNAV_BUS_NAMESPACES: '${TRUSTNAV_NAMESPACES:-["uav1"]}'

x-slim: &slim
  BASE_IMAGE: python:3.11-slim
  ZENOH_VERSION: ${ZENOH_VERSION:-1.10.2}

x-cuda: &cuda
  BASE_IMAGE: ${TRUSTNAV_CUDA_IMAGE:-nvidia/cuda:12.8.1-base-ubuntu24.04}
  TORCH_SPEC: ${TRUSTNAV_TORCH_SPEC:-torch==2.13.0}
  TORCH_INDEX_URL: ${TRUSTNAV_TORCH_INDEX_URL:-}
  ZENOH_VERSION: ${ZENOH_VERSION:-1.10.2}

x-gpu: &gpu
  resources:
    reservations:
      devices:
        - driver: nvidia
          count: 1
          capabilities: [gpu]

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    # All interfaces, so the companion computer reaches it; no REST API, no multicast scouting.
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "none"]

  reliability:
    image: trustnav/reliability:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        <<: *cuda
        PACKAGES: schemas services/reliability .
        SERVICES: reliability
        IMPORTS: torch cv2
    command: ["trustnav", "service", "reliability"]
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    depends_on: [router]
    deploy: *gpu
    environment:
      <<: *bus
      TRUSTNAV_RELIABILITY_CHECKPOINT:  # e.g. /checkpoints/reliability (default: the shipped one)
    volumes:
      - ${TRUSTNAV_CHECKPOINTS:-../checkpoints}:/checkpoints:ro

  planner:
    image: trustnav/planner:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        <<: *cuda
        PACKAGES: schemas services/planner .
        SERVICES: planner
        IMPORTS: torch diffusers
    command: ["trustnav", "service", "planner"]
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    depends_on: [router]
    deploy: *gpu
    environment:
      <<: *bus
      TRUSTNAV_PLANNER_CHECKPOINT:  # e.g. /checkpoints/planner (default: the shipped one)
    volumes:
      - ${TRUSTNAV_CHECKPOINTS:-../checkpoints}:/checkpoints:ro

  mapping:
    image: trustnav/mapping:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        <<: *slim
        PACKAGES: schemas services/mapping .
        SERVICES: mapping
        IMPORTS: scipy edt threadpoolctl cv2
        FORBID: torch open3d
    command: ["trustnav", "service", "mapping"]
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    depends_on: [router]
    environment:
      <<: *bus

  recorder:
    image: trustnav/cli:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        <<: *slim
        PACKAGES: schemas .
        SERVICES: recorder
        IMPORTS: mcap foxglove
        FORBID: torch open3d
    # An existing file is never overwritten: the recorder adds the time to the name.
    command: ["trustnav", "service", "recorder", "--output", "/recordings/flight.mcap"]
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    depends_on: [router]
    environment:
      <<: *bus
    volumes:
      - ${TRUSTNAV_RECORDINGS:-../runs}:/recordings

  vehicle_gateway:
    image: trustnav/gateway:latest
    profiles: [vehicle, sim]
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        <<: *slim
        PACKAGES: schemas services/vehicle_gateway .
        SERVICES: vehicle_gateway
        IMPORTS: pymavlink
        FORBID: torch open3d
    command: ["trustnav", "service", "vehicle_gateway"]
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    environment:
      <<: *bus
      TRUSTNAV_BUS_MODE: client  # across the radio link every sample goes through the router
      TRUSTNAV_GATEWAY_MAVLINK:  # default udpin:127.0.0.1:14550; a serial port needs `devices:`

  realsense_camera:
    image: trustnav/camera:latest
    profiles: [vehicle]
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        <<: *slim
        DEBIAN_PACKAGES: libusb-1.0-0 libudev1
        PACKAGES: schemas services/camera[realsense] .
        SERVICES: realsense_camera
        IMPORTS: pyrealsense2
        FORBID: torch open3d
    command: ["trustnav", "service", "realsense_camera"]
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    privileged: true  # USB access to the camera, which re-enumerates when the stream starts
    volumes:
      - /dev:/dev
    environment:
      <<: *bus
      TRUSTNAV_BUS_MODE: client
      TRUSTNAV_REALSENSE_SERIAL:
      TRUSTNAV_REALSENSE_FPS:
      TRUSTNAV_REALSENSE_MOUNT__OFFSET_M:  # e.g. [0.12, 0.0, 0.03]
      TRUSTNAV_REALSENSE_MOUNT__RPY_DEG:  # e.g. [0, 10, 0]

  sim_vehicle:
    image: trustnav/sim:latest
    profiles: [sim]
    build: &sim-build
      context: ..
      dockerfile: docker/Dockerfile
      args:
        <<: *slim
        DEBIAN_PACKAGES: libusb-1.0-0 libgl1 libegl1 libx11-6 libudev1 libidn2-0
        PACKAGES: schemas sim .
        SERVICES: sim_vehicle sim_camera
        IMPORTS: open3d cv2
        FORBID: torch
    command: ["trustnav", "service", "sim_vehicle"]
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    depends_on: [router]
    environment:
      <<: *bus

  sim_camera:
    image: trustnav/sim:latest
    profiles: [sim]
    build: *sim-build
    command: ["trustnav", "service", "sim_camera"]
    network_mode: host
    ipc: host  # zenoh shared memory between containers (large frames without a TCP copy)
    restart: unless-stopped
    depends_on: [router]
    environment:
      <<: *bus
