# hemotwin scaled out on one PostgreSQL: 2 API replicas (no jobs run there) and
# 2 worker processes (no HTTP), all stateless; the database holds everything.
#
#   docker compose up --build
#   docker compose exec api-1 cat /data/admin.key          # written once, by one replica
#   curl http://127.0.0.1:8080/readyz                      # api-1; api-2 is on :8081
#
# Put a load balancer in front of the API replicas (health check: GET /readyz). Add
# workers with `docker compose up --scale worker=N` (the compose names them worker-1…).
# Replace the password before anything but a trial.

x-hemotwin: &hemotwin
  build: .
  image: hemotwin
  restart: unless-stopped
  depends_on:
    postgres:
      condition: service_healthy
  environment: &env
    HEMOTWIN_DATABASE_URL: postgres://hemotwin:hemotwin@postgres:5432/hemotwin
    HEMOTWIN_LOG_FORMAT: json

services:
  postgres:
    image: postgres:15-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: hemotwin
      POSTGRES_PASSWORD: hemotwin
      POSTGRES_DB: hemotwin
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U hemotwin -d hemotwin"]
      interval: 2s
      timeout: 5s
      retries: 30

  api-1:
    <<: *hemotwin
    command: ["serve", "--no-worker"]
    environment:
      <<: *env
      HEMOTWIN_ADDR: 0.0.0.0:8080
    volumes: ["api-keys:/data"]
    ports: ["8080:8080"]

  api-2:
    <<: *hemotwin
    command: ["serve", "--no-worker"]
    environment:
      <<: *env
      HEMOTWIN_ADDR: 0.0.0.0:8080
    volumes: ["api-keys:/data"]
    ports: ["8081:8080"]

  worker:
    <<: *hemotwin
    command: ["worker", "--metrics-addr", "0.0.0.0:9090"]
    deploy:
      replicas: 2
    # SIGTERM hands a running job back to the queue; give it time to stop the fit.
    stop_grace_period: 30s

volumes:
  # The API replicas share it: the one that creates the first admin key writes it here.
  api-keys:
  postgres-data:
