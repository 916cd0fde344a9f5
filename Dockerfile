# fauna serve in a container: a release build with every feature, run as a
# non-root user with the database and data directory on the /data volume.
#
#   docker build -t fauna .
#   docker run -p 8080:8080 -v fauna-data:/data \
#     -v $PWD/tokens:/etc/fauna/tokens:ro fauna
#
# Outside loopback the server needs a token file (one `read TOKEN` or
# `write TOKEN` per line), mounted at /etc/fauna/tokens.

FROM rust:1-bookworm AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends g++ libopenblas-dev libgfortran-12-dev \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src src
COPY migrations migrations
COPY openapi.yaml openapi.yaml
COPY web web
RUN cargo build --release --locked --features sdp --bin fauna \
 && cp target/release/fauna /usr/local/bin/fauna

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends libopenblas0-pthread libgfortran5 libstdc++6 curl ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin fauna \
 && mkdir -p /data /etc/fauna \
 && chown fauna:fauna /data
COPY --from=build /usr/local/bin/fauna /usr/local/bin/fauna
ENV OPENBLAS_NUM_THREADS=1
USER fauna
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
  CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["fauna", "serve", "--addr", "0.0.0.0:8080", "--db", "/data/fauna.db", "--data-dir", "/data/files", "--token-file", "/etc/fauna/tokens"]
