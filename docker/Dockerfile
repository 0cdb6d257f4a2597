# polishcell for a cell PC. Build from the repository root:
#   docker build -f docker/Dockerfile -t polishcell .
# Today the image carries the command line (the planner); the service, its data volume and the
# compose file arrive with the service.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/polishcell
COPY pyproject.toml README.md ./
COPY app ./app
COPY core ./core
COPY drivers ./drivers
COPY web ./web
RUN pip install . && useradd --system --create-home --home-dir /var/lib/polishcell polishcell

USER polishcell
WORKDIR /var/lib/polishcell
ENTRYPOINT ["polishcell"]
CMD ["--help"]
