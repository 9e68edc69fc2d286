# syntax=docker/dockerfile:1
# mmvi container: multi-stage build, slim runtime with the Vulkan loader, lavapipe as the CPU
# fallback, and the NVIDIA container runtime's driver path for GPUs.
#   docker build -f deploy/Dockerfile -t mmvi .
#   docker run --gpus all -p 8080:8080 -v mmvi-data:/var/lib/mmvi/data \
#     -v "$PWD/deploy/tokens.toml:/run/secrets/mmvi_tokens:ro" -e MMVI_TOKENS=/run/secrets/mmvi_tokens mmvi
# The image listens on 0.0.0.0, which `mmvi serve` refuses without a tokens file: mount one
# (compose and Kubernetes do) or, on a trusted isolated network only, add -e MMVI_INSECURE=1.
# deploy/container-steps.sh rehearses these steps in a plain shell where Docker does not run.

FROM rust:1.95-bookworm AS builder
WORKDIR /src
COPY . .
# The same build step as the README's.
RUN cargo build --release --locked --bin mmvi

FROM debian:bookworm-slim AS runtime
RUN apt-get update \
 && apt-get install -y --no-install-recommends libvulkan1 mesa-vulkan-drivers ca-certificates curl \
 && rm -rf /var/lib/apt/lists/*
# The NVIDIA container runtime mounts the driver and its Vulkan ICD when these ask for the
# graphics capability; without a GPU, wgpu falls back to lavapipe (mesa-vulkan-drivers).
ENV NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility \
    MMVI_LISTEN=0.0.0.0:8080 \
    MMVI_DATA_DIR=/var/lib/mmvi/data \
    RUST_LOG=info
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/mmvi --shell /usr/sbin/nologin mmvi \
 && mkdir -p /var/lib/mmvi/data \
 && chown -R mmvi:mmvi /var/lib/mmvi
COPY --from=builder /src/target/release/mmvi /usr/local/bin/mmvi
USER 10001:10001
VOLUME ["/var/lib/mmvi/data"]
EXPOSE 8080
HEALTHCHECK --interval=15s --timeout=3s --start-period=20s --retries=3 \
  CMD curl -fsS http://127.0.0.1:8080/api/health || exit 1
ENTRYPOINT ["/usr/local/bin/mmvi", "serve"]
