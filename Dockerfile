# Multi-stage build. The build stage runs exactly the README's build command, whose code
# .ci/run lints and type-checks in the release profile (`cargo clippy --release`).
FROM rust:1-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /data tactician \
    && mkdir -p /data && chown tactician /data
COPY --from=build /src/target/release/tactician /usr/local/bin/tactician
USER tactician
WORKDIR /data
VOLUME /data
# The recommended safety envelope (docs/exploration.md): no lane change with the rear car
# under 10 m or under one second behind at its own speed.
ENV TACTICIAN_LISTEN=0.0.0.0:8080 \
    TACTICIAN_DATABASE_URL=sqlite:///data/tactician.db \
    TACTICIAN_LOG_FORMAT=json \
    TACTICIAN_MIN_REAR_GAP_M=10 \
    TACTICIAN_MIN_REAR_TIME_GAP_S=1.0
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=5s --retries=3 \
    CMD ["tactician", "healthcheck", "--url", "http://127.0.0.1:8080"]
ENTRYPOINT ["tactician"]
CMD ["serve"]
