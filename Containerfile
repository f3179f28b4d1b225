# One image for every piece of the fleet: `fleet emulator`, `fleet agent`, `fleet sim`, `fleet dashboard`.
# Build:  podman build -t seabed-fleet -f Containerfile .     (or docker build ...)
# Run:    see compose.yaml; each piece is configured by environment and a mounted mission config.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    MAVLINK20=1

WORKDIR /opt/seabed-fleet
COPY pyproject.toml README.md LICENSE ./
COPY fleet ./fleet
COPY vehicle_agent ./vehicle_agent
COPY channel_emulator ./channel_emulator
COPY shoreside ./shoreside
COPY commands ./commands
COPY simulation ./simulation
COPY configs ./configs
RUN pip install . && useradd --create-home --uid 1000 fleet \
    && mkdir -p /out /var/cache/seabed-fleet && chown fleet /out /var/cache/seabed-fleet

USER fleet
# The vehicle's kernels compiled at build time (`fleet compile`), so that an agent starts in about a second
# instead of compiling for a minute after its mission has begun. numba keys its cache by CPU: on a host
# whose CPU differs from the build machine's, the agents compile again (and say so in their logs).
ENV NUMBA_CACHE_DIR=/var/cache/seabed-fleet/numba
RUN fleet compile configs/two_vehicles.toml
# FLEET_CONFIG (mission TOML), FLEET_ROUTER (tls/HOST:PORT), FLEET_CREDENTIALS (the folder of `fleet keys
# init`, mounted read-only: the fleet CA's certificate and this piece's certificate and key), FLEET_VEHICLE
# (agent), FLEET_EPOCH (optional shared mission epoch, Unix s), FLEET_OUT (results folder) are read by every
# subcommand. A dashboard listening on 0.0.0.0 wants the operator's login (FLEET_DASHBOARD_PASSWORD, or the
# token it prints).
ENV FLEET_CONFIG=/opt/seabed-fleet/configs/two_vehicles.toml \
    FLEET_OUT=/out \
    FLEET_CREDENTIALS=/credentials
VOLUME ["/out", "/credentials"]
EXPOSE 7447 8080
ENTRYPOINT ["fleet"]
CMD ["--help"]
