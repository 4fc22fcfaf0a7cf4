# flmpc for a companion computer: amd64 and arm64 (python:3.11-slim is multi-arch), non-root.
#   docker buildx build --platform linux/amd64,linux/arm64 -f docker/Dockerfile -t flmpc .
#   docker run --rm --network host --device /dev/ttyAMA0 flmpc \
#       --connect serial:///dev/ttyAMA0:921600 helix-sih
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/flmpc
COPY pyproject.toml README.md ./
COPY offboard ./offboard
COPY sitl_plant ./sitl_plant
COPY mission ./mission
RUN pip install . \
    && useradd --create-home --uid 1000 --groups dialout flmpc
USER flmpc
WORKDIR /home/flmpc
ENTRYPOINT ["flmpc", "offboard"]
CMD ["--connect", "udpin://0.0.0.0:14540", "helix-sih"]
