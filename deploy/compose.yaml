# Tactician scaled out on PostgreSQL (docs/scaling.md): two API replicas behind nginx, which
# spreads requests round-robin (its default), and one worker. Build and start from the
# repository's root with an admin token of your own:
#   TACTICIAN_ADMIN_TOKEN=$(openssl rand -hex 24) docker compose -f deploy/compose.yaml up --build
# The API is then on http://localhost:8080. tests/api/deploy.rs checks that every flag and
# variable below is one `tactician serve` accepts.
services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: "tactician"
      POSTGRES_PASSWORD: "tactician"
      POSTGRES_DB: "tactician"
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "tactician"]
      interval: 5s
      retries: 10

  api1:
    build: ..
    command: ["serve", "--role", "api"]
    environment:
      TACTICIAN_DATABASE_URL: "postgres://tactician:tactician@db:5432/tactician?sslmode=disable"
      TACTICIAN_LISTEN: "0.0.0.0:8080"
      TACTICIAN_ADMIN_TOKEN: "${TACTICIAN_ADMIN_TOKEN:?set TACTICIAN_ADMIN_TOKEN}"
      TACTICIAN_DB_POOL_SIZE: "10"
      TACTICIAN_POLL_INTERVAL_MS: "250"
      TACTICIAN_MIN_REAR_GAP_M: "10"
      TACTICIAN_MIN_REAR_TIME_GAP_S: "1.0"
      TACTICIAN_LOG_FORMAT: "json"
    depends_on:
      db:
        condition: service_healthy

  api2:
    build: ..
    command: ["serve", "--role", "api"]
    environment:
      TACTICIAN_DATABASE_URL: "postgres://tactician:tactician@db:5432/tactician?sslmode=disable"
      TACTICIAN_LISTEN: "0.0.0.0:8080"
      TACTICIAN_ADMIN_TOKEN: "${TACTICIAN_ADMIN_TOKEN:?set TACTICIAN_ADMIN_TOKEN}"
      TACTICIAN_DB_POOL_SIZE: "10"
      TACTICIAN_POLL_INTERVAL_MS: "250"
      TACTICIAN_MIN_REAR_GAP_M: "10"
      TACTICIAN_MIN_REAR_TIME_GAP_S: "1.0"
      TACTICIAN_LOG_FORMAT: "json"
    depends_on:
      db:
        condition: service_healthy

  worker:
    build: ..
    command: ["serve", "--role", "worker", "--training-threads", "2"]
    environment:
      TACTICIAN_DATABASE_URL: "postgres://tactician:tactician@db:5432/tactician?sslmode=disable"
      TACTICIAN_LISTEN: "0.0.0.0:8080"
      TACTICIAN_ADMIN_TOKEN: "${TACTICIAN_ADMIN_TOKEN:?set TACTICIAN_ADMIN_TOKEN}"
      TACTICIAN_DB_POOL_SIZE: "6"
      TACTICIAN_LEASE_SECS: "30"
      TACTICIAN_MIN_REAR_GAP_M: "10"
      TACTICIAN_MIN_REAR_TIME_GAP_S: "1.0"
      TACTICIAN_LOG_FORMAT: "json"
    depends_on:
      db:
        condition: service_healthy

  proxy:
    image: nginx:1.27
    ports:
      - "8080:8080"
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    depends_on:
      - api1
      - api2

volumes:
  pgdata: {}
