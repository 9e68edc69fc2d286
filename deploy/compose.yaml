# One host: `docker compose -f deploy/compose.yaml up -d` (needs the NVIDIA container toolkit
# for the GPU; without it, remove the `deploy.resources` block and mmvi renders on lavapipe).
services:
  mmvi:
    image: mmvi:latest
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    ports:
      - "8080:8080"
    environment:
      MMVI_LISTEN: "0.0.0.0:8080"
      MMVI_DATA_DIR: /var/lib/mmvi/data
      MMVI_TOKENS: /run/secrets/mmvi_tokens
      RUST_LOG: info
    volumes:
      - mmvi-data:/var/lib/mmvi/data
    secrets:
      - mmvi_tokens
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/api/health"]
      interval: 15s
      timeout: 3s
      retries: 3
    restart: unless-stopped
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu, graphics, compute, utility]
volumes:
  mmvi-data: {}
secrets:
  mmvi_tokens:
    file: ./tokens.toml
