# The fleet as containers: the channel emulator (with the Zenoh router), one agent per vehicle, the
# simulator and the dashboard. Every service runs the same image (Containerfile) with the `fleet` entry
# point, is configured by environment, and reads the mission from the mounted config folder.
#
#   podman compose up        (or: docker compose up)
#   FLEET_CONFIG_DIR=./my_configs FLEET_MISSION=my_fleet.toml podman compose up
#
# Agents reach each other only through the emulator's router (service `emulator`, port 7447), over mutual
# TLS: every service joins as its own identity, from the credentials folder mounted read-only at
# /credentials (FLEET_CREDENTIALS). Make it once, naming the router's host name for its certificate, and
# keep the CA's private key out of what the containers see (docs/security.md):
#
#   fleet keys init --config configs/two_vehicles.toml --out credentials --host emulator
#   mv credentials/ca.key /somewhere/safe/
#
# The containers run as uid 1000: the key files (mode 0600) must belong to it. The dashboard listens on
# every address of its container, so it wants the operator's login: the token is in its log
# (`dashboard: http://0.0.0.0:8080/?token=...`), or set FLEET_DASHBOARD_PASSWORD.
# Without FLEET_EPOCH the emulator's start is mission time 0 and the simulator asks the emulator for it.
# Add one `agent-<name>` service per vehicle of the mission config.

services:
  emulator:
    image: seabed-fleet
    build:
      context: .
      dockerfile: Containerfile
    command: ["emulator", "--listen", "tls/0.0.0.0:7447"]
    volumes:
      - "${FLEET_CONFIG_DIR:-./configs}:/config:ro"
      - "${FLEET_OUT_DIR:-./runs/compose}:/out"
      - "${FLEET_CREDENTIALS_DIR:-./credentials}:/credentials:ro"
    environment:
      FLEET_CONFIG: "/config/${FLEET_MISSION:-two_vehicles.toml}"
      FLEET_ROUTER: "tls/emulator:7447"
      FLEET_CREDENTIALS: "/credentials"
      FLEET_EPOCH: "${FLEET_EPOCH:-}"
      FLEET_OUT: "/out"
    ports:
      - "7447:7447"

  sim:
    image: seabed-fleet
    build:
      context: .
      dockerfile: Containerfile
    command: ["sim"]
    volumes:
      - "${FLEET_CONFIG_DIR:-./configs}:/config:ro"
      - "${FLEET_OUT_DIR:-./runs/compose}:/out"
      - "${FLEET_CREDENTIALS_DIR:-./credentials}:/credentials:ro"
    environment:
      FLEET_CONFIG: "/config/${FLEET_MISSION:-two_vehicles.toml}"
      FLEET_ROUTER: "tls/emulator:7447"
      FLEET_CREDENTIALS: "/credentials"
      FLEET_EPOCH: "${FLEET_EPOCH:-}"
      FLEET_OUT: "/out"
    depends_on: ["emulator"]

  agent-auv1:
    image: seabed-fleet
    build:
      context: .
      dockerfile: Containerfile
    command: ["agent"]
    volumes:
      - "${FLEET_CONFIG_DIR:-./configs}:/config:ro"
      - "${FLEET_OUT_DIR:-./runs/compose}:/out"
      - "${FLEET_CREDENTIALS_DIR:-./credentials}:/credentials:ro"
    environment:
      FLEET_CONFIG: "/config/${FLEET_MISSION:-two_vehicles.toml}"
      FLEET_ROUTER: "tls/emulator:7447"
      FLEET_CREDENTIALS: "/credentials"
      FLEET_EPOCH: "${FLEET_EPOCH:-}"
      FLEET_OUT: "/out"
      FLEET_VEHICLE: "auv1"

  agent-auv2:
    image: seabed-fleet
    build:
      context: .
      dockerfile: Containerfile
    command: ["agent"]
    volumes:
      - "${FLEET_CONFIG_DIR:-./configs}:/config:ro"
      - "${FLEET_OUT_DIR:-./runs/compose}:/out"
      - "${FLEET_CREDENTIALS_DIR:-./credentials}:/credentials:ro"
    environment:
      FLEET_CONFIG: "/config/${FLEET_MISSION:-two_vehicles.toml}"
      FLEET_ROUTER: "tls/emulator:7447"
      FLEET_CREDENTIALS: "/credentials"
      FLEET_EPOCH: "${FLEET_EPOCH:-}"
      FLEET_OUT: "/out"
      FLEET_VEHICLE: "auv2"

  dashboard:
    image: seabed-fleet
    build:
      context: .
      dockerfile: Containerfile
    command: ["dashboard", "--config", "/config/${FLEET_MISSION:-two_vehicles.toml}", "--host", "0.0.0.0", "--router", "tls/emulator:7447"]
    volumes:
      - "${FLEET_CONFIG_DIR:-./configs}:/config:ro"
      - "${FLEET_OUT_DIR:-./runs/compose}:/out"
      - "${FLEET_CREDENTIALS_DIR:-./credentials}:/credentials:ro"
    environment:
      FLEET_CONFIG: "/config/${FLEET_MISSION:-two_vehicles.toml}"
      FLEET_ROUTER: "tls/emulator:7447"
      FLEET_CREDENTIALS: "/credentials"
      FLEET_EPOCH: "${FLEET_EPOCH:-}"
      FLEET_OUT: "/out"
      FLEET_DASHBOARD_PASSWORD: "${FLEET_DASHBOARD_PASSWORD:-}"
    ports:
      - "8080:8080"
    depends_on: ["emulator"]
