# Build the release binary, then run it on a slim base with the database on a volume.
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src src
COPY migrations migrations
COPY openapi.yaml openapi.yaml
RUN cargo build --release --locked --bin hemotwin

FROM debian:bookworm-slim
# The certificate roots webhook deliveries to https receivers are verified against.
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --system --uid 10001 hemotwin && mkdir /data && chown hemotwin /data
COPY --from=build /src/target/release/hemotwin /usr/local/bin/hemotwin
USER hemotwin
VOLUME /data
EXPOSE 8080
ENV HEMOTWIN_ADDR=0.0.0.0:8080 \
    HEMOTWIN_DATABASE_URL=sqlite:///data/hemotwin.db \
    HEMOTWIN_ADMIN_KEY_FILE=/data/admin.key \
    HEMOTWIN_LOG_FORMAT=json
ENTRYPOINT ["hemotwin"]
CMD ["serve"]
