# polishcell on a cell PC. From this directory:
#   docker compose up -d --build                       # SQLite on the data volume
#   docker compose --profile postgres up -d --build    # with the PostgreSQL service below
# Before the first start: the secret key (secrets/polishcell_secret_key) and, optionally,
# polishcell.env; see README.md. Values like ${POLISHCELL_PUBLISH} come from the shell or
# from a file named .env here (compose's own variables, not the container's).
name: polishcell

services:
  polishcell:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: polishcell:latest
    restart: unless-stopped
    # tini as PID 1: reaps the worker's processes and forwards SIGTERM.
    init: true
    # The worker ends a running job, flushes telemetry and closes the devices on SIGTERM
    # (up to 15 s before the service terminates it): give it that, not docker's 10 s.
    stop_grace_period: 40s
    # POLISHCELL_* settings for the container (POLISHCELL_CELL_CONFIG, POLISHCELL_DATABASE_URL,
    # ...); optional. `required` needs Docker Compose 2.24 or later.
    env_file:
      - path: polishcell.env
        required: false
    environment:
      POLISHCELL_SECRET_KEY_FILE: /run/secrets/polishcell_secret_key
      # The cell file mounted below (or a built-in cell's name: sim, ur10e, ur10-cb3-netft).
      # POLISHCELL_CELL_CONFIG: /etc/polishcell/cell.toml
    secrets:
      - polishcell_secret_key
    volumes:
      - polishcell-data:/data
      # - ./cell.toml:/etc/polishcell/cell.toml:ro
    ports:
      # Host address:port to publish on: only this machine by default. Set POLISHCELL_PUBLISH
      # to the cell network's address, e.g. 192.168.1.10:8000, to serve the cell network.
      - "${POLISHCELL_PUBLISH:-127.0.0.1:8000}:8000"
    # Real time: the worker asks for SCHED_FIFO (POLISHCELL_REALTIME_PRIORITY, 50) and runs
    # under the normal scheduler if refused. The image's user is not root, and docker gives a
    # non-root process no added capabilities, so what grants SCHED_FIFO is the rtprio limit
    # (up to that priority, no capability needed). CAP_SYS_NICE matters only for a container
    # run as root (user: "0").
    ulimits:
      rtprio: 50
    # cap_add: [SYS_NICE]
    depends_on:
      postgres:
        condition: service_healthy
        required: false

  postgres:
    image: postgres:16-bookworm
    profiles: [postgres]
    restart: unless-stopped
    environment:
      POSTGRES_USER: polishcell
      POSTGRES_DB: polishcell
      POSTGRES_PASSWORD_FILE: /run/secrets/postgres_password
    # With this profile, polishcell.env names it (same password as secrets/postgres_password):
    #   POLISHCELL_DATABASE_URL=postgresql+psycopg://polishcell:PASSWORD@postgres:5432/polishcell
    secrets:
      - postgres_password
    volumes:
      - postgres-data:/var/lib/postgresql/data
    # Reached from polishcell over the compose network only; no port published.
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U polishcell -d polishcell"]
      interval: 5s
      timeout: 5s
      retries: 12

secrets:
  polishcell_secret_key:
    file: ./secrets/polishcell_secret_key
  postgres_password:
    file: ./secrets/postgres_password

volumes:
  polishcell-data:
  postgres-data:
