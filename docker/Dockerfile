# polishcell for a cell PC: the HTTP service (API, worker) on its data volume.
# Build from the repository root:   docker build -f docker/Dockerfile -t polishcell .
# Run it with docker/compose.yaml; docker/README.md says how (secret, cell file, PostgreSQL).
#
# Every dependency has a manylinux wheel for CPython 3.11 on x86_64, ur_rtde 1.6 included
# (ur_rtde-1.6.5-cp311-cp311-manylinux_2_17_x86_64), so no compiler is needed. On arm64 there
# is no ur_rtde wheel: pip builds it from source and the image then needs build-essential,
# cmake and libboost-system-dev, libboost-thread-dev and libboost-program-options-dev first.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# A fixed uid, so a bind-mounted data directory or secret file can be given to it on the host.
# The data dir is the service user's only (0700, as the service makes one): the database in it
# holds the password hashes.
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/polishcell --create-home \
        --shell /usr/sbin/nologin polishcell \
    && install -d -o polishcell -g polishcell -m 0700 /data

# The entrypoint runs in front of every command, `docker compose run` ones included;
# `docker compose exec` skips it, so name it there:
#   docker compose exec polishcell polishcell-entrypoint polishcell user create ...
# It does two things:
# - POLISHCELL_SECRET_KEY_FILE / POLISHCELL_DATABASE_URL_FILE: read the setting from that file
#   (a compose secret under /run/secrets), as the postgres image does with *_FILE.
# - POLISHCELL_HOST unset: bind the container's own address. Production refuses 0.0.0.0
#   (app/config/settings.py), and in a container that address is all the outside can reach anyway:
#   which host interfaces get port 8000 is decided by the port mapping (compose `ports:`).
# The script's lines are single-quoted on purpose: they are written, not expanded, here.
# hadolint ignore=SC2016
RUN printf '%s\n' \
        '#!/bin/sh' \
        'set -eu' \
        'for name in POLISHCELL_SECRET_KEY POLISHCELL_DATABASE_URL; do' \
        '    eval "file=\${${name}_FILE:-}"' \
        '    if [ -n "$file" ]; then' \
        '        value=$(cat "$file")' \
        '        if [ -z "$value" ]; then echo "polishcell: ${name}_FILE $file is empty" >&2; exit 2; fi' \
        '        export "$name=$value"' \
        '    fi' \
        'done' \
        'if [ -z "${POLISHCELL_HOST:-}" ]; then' \
        '    POLISHCELL_HOST=$(python -c "import socket; print(socket.gethostbyname(socket.gethostname()))")' \
        '    export POLISHCELL_HOST' \
        'fi' \
        'exec "$@"' \
        > /usr/local/bin/polishcell-entrypoint \
    && chmod 0755 /usr/local/bin/polishcell-entrypoint

WORKDIR /opt/polishcell
# Exactly what the runtime lock names (hashes checked), in a layer of its own that a code
# change does not rebuild. It includes the `postgres` extra: psycopg with libpq bundled in its
# binary wheel, so that POLISHCELL_DATABASE_URL may name a PostgreSQL server
# (postgresql+psycopg://...) without a second image; SQLite needs nothing.
COPY requirements.txt ./
RUN pip install --no-cache-dir --require-hashes -r requirements.txt
COPY pyproject.toml README.md ./
COPY app ./app
COPY core ./core
COPY drivers ./drivers
COPY web ./web
COPY migrations ./migrations
# The package itself: nothing more to fetch (its dependencies and setuptools are installed).
RUN pip install --no-cache-dir --no-deps --no-build-isolation .

# Production: the settings refuse the development secret key, so the container does not start
# until POLISHCELL_SECRET_KEY (or POLISHCELL_SECRET_KEY_FILE) is set.
ENV POLISHCELL_ENVIRONMENT=production \
    POLISHCELL_DATA_DIR=/data \
    POLISHCELL_PORT=8000

USER 10001:10001
WORKDIR /var/lib/polishcell
VOLUME ["/data"]
EXPOSE 8000

# /healthz on the address the service binds (see the entrypoint); no curl in the slim image,
# and no proxy: a cell PC's HTTP_PROXY must not catch a request to the container itself.
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, socket, urllib.request as r; h = os.environ.get('POLISHCELL_HOST') or socket.gethostbyname(socket.gethostname()); h = '[' + h + ']' if ':' in h else h; r.build_opener(r.ProxyHandler({})).open('http://%s:%s/healthz' % (h, os.environ.get('POLISHCELL_PORT', '8000')), timeout=4)"]

ENTRYPOINT ["polishcell-entrypoint"]
CMD ["polishcell", "serve"]
