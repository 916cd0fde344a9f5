# fauna's three roles on one Docker host: PostgreSQL, one API process and
# two worker processes (the image of ./Dockerfile). Until blobs move to an
# object store the API and the workers share the data volume.
#
#   printf 'write CHANGE-ME\n' > tokens
#   docker compose up --build
#
# The API listens on http://localhost:8080 (Authorization: Bearer CHANGE-ME).
# tests/compose.rs runs the api and worker commands below as written (paths,
# address and database moved to a test's own) against a real PostgreSQL.

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: fauna
      POSTGRES_PASSWORD: fauna
      POSTGRES_DB: fauna
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "fauna", "-d", "fauna"]
      interval: 2s
      retries: 30

  api:
    build: .
    entrypoint:
      - fauna
      - serve
      - --addr
      - 0.0.0.0:8080
      - --workers
      - "0"
      - --db
      - postgres://fauna:fauna@postgres:5432/fauna
      - --data-dir
      - /data/files
      - --token-file
      - /etc/fauna/tokens
    ports:
      - "8080:8080"
    volumes:
      - fauna-data:/data
      - ./tokens:/etc/fauna/tokens:ro
    depends_on:
      postgres:
        condition: service_healthy

  worker:
    build: .
    entrypoint:
      - fauna
      - worker
      - --db
      - postgres://fauna:fauna@postgres:5432/fauna
      - --data-dir
      - /data/files
    deploy:
      replicas: 2
    # a worker serves no HTTP: the image's HEALTHCHECK is the API's
    healthcheck:
      disable: true
    stop_grace_period: 60s
    volumes:
      - fauna-data:/data
    depends_on:
      postgres:
        condition: service_healthy

volumes:
  postgres-data:
  fauna-data:
