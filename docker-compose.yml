# fauna's roles on one Docker host: PostgreSQL, an S3-compatible store
# (MinIO; any other will do: point AWS_ENDPOINT_URL at it), one API process
# and two worker processes (the image of ./Dockerfile). The API and the
# workers share no volume: the files go to the bucket, each process keeps
# only its scratch (in the image's /data, a volume of each container's own).
#
#   printf 'write CHANGE-ME\n' > tokens
#   docker compose up --build
#
# The API listens on http://localhost:8080 (Authorization: Bearer CHANGE-ME).
# tests/compose.rs runs the api and worker commands below as written (paths,
# address, database and store moved to a test's own) against a real
# PostgreSQL and a real S3-compatible server.

x-store: &store
  AWS_ENDPOINT_URL: http://s3:9000
  AWS_ACCESS_KEY_ID: fauna
  AWS_SECRET_ACCESS_KEY: CHANGE-ME-TOO
  AWS_REGION: us-east-1
  AWS_ALLOW_HTTP: "true"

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

  s3:
    image: minio/minio
    command: ["server", "/data"]
    environment:
      MINIO_ROOT_USER: fauna
      MINIO_ROOT_PASSWORD: CHANGE-ME-TOO
    volumes:
      - s3-data:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 2s
      retries: 30

  # makes the bucket `fauna` once the store answers, then exits
  bucket:
    image: minio/mc
    entrypoint:
      - sh
      - -c
      - mc alias set s3 http://s3:9000 fauna CHANGE-ME-TOO && mc mb --ignore-existing s3/fauna
    depends_on:
      s3:
        condition: service_healthy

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
      - --store
      - s3://fauna
      - --data-dir
      - /data/scratch
      - --token-file
      - /etc/fauna/tokens
    environment: *store
    ports:
      - "8080:8080"
    volumes:
      - ./tokens:/etc/fauna/tokens:ro
    depends_on:
      postgres:
        condition: service_healthy
      bucket:
        condition: service_completed_successfully

  worker:
    build: .
    entrypoint:
      - fauna
      - worker
      - --db
      - postgres://fauna:fauna@postgres:5432/fauna
      - --store
      - s3://fauna
      - --data-dir
      - /data/scratch
    environment: *store
    deploy:
      replicas: 2
    # a worker serves no HTTP: the image's HEALTHCHECK is the API's
    healthcheck:
      disable: true
    stop_grace_period: 60s
    depends_on:
      postgres:
        condition: service_healthy
      bucket:
        condition: service_completed_successfully

volumes:
  postgres-data:
  s3-data:
