# One image for every piece of the fleet: `fleet emulator`, `fleet agent`, `fleet sim`, `fleet dashboard`.
# Build:  podman build -t seabed-fleet -f Containerfile .     (or docker build ...)
# Run:    see compose.yaml; each piece is configured by environment and a mounted mission config.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    MAVLINK20=1

WORKDIR /opt/seabed-fleet
COPY pyproject.toml README.md ./
COPY fleet ./fleet
COPY vehicle_agent ./vehicle_agent
COPY channel_emulator ./channel_emulator
COPY shoreside ./shoreside
COPY configs ./configs
RUN pip install . && useradd --create-home --uid 1000 fleet && mkdir -p /out && chown fleet /out

USER fleet
# FLEET_CONFIG (mission TOML), FLEET_ROUTER (tcp/HOST:PORT), FLEET_VEHICLE (agent), FLEET_EPOCH (optional
# shared mission epoch, Unix s), FLEET_OUT (results folder) are read by every subcommand.
ENV FLEET_CONFIG=/opt/seabed-fleet/configs/two_vehicles.toml \
    FLEET_OUT=/out
VOLUME ["/out"]
EXPOSE 7447 8080
ENTRYPOINT ["fleet"]
CMD ["--help"]
