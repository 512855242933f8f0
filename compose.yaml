# Scale-out deployment (docs/scale-out.md): two service replicas and two queue workers sharing one Redis queue
# (Dramatiq) and one PostgreSQL store.   docker compose up --build   (or podman-compose up --build)
#   service replicas: http://127.0.0.1:8000 and http://127.0.0.1:8001 (put a load balancer in front in production)
# The single-container default (SQLite + local worker pool) needs none of this:
#   docker run -p 127.0.0.1:8000:8000 -v servoplan-data:/data servoplan:latest
x-servoplan-env: &servoplan-env
  SERVOPLAN_DATABASE_URL: "postgresql+psycopg://servoplan:servoplan@postgres:5432/servoplan"
  SERVOPLAN_QUEUE_URL: "redis://redis:6379/0"
  SERVOPLAN_LEASE_S: "15"          # a worker silent this long lost its job: retried elsewhere
  SERVOPLAN_MAX_ATTEMPTS: "2"      # then FAILED with the reason
  # SERVOPLAN_API_KEY: "change-me-please"   # then every route but /health needs 'Authorization: Bearer ...'

x-depends: &depends
  redis:
    condition: service_healthy
  postgres:
    condition: service_healthy

services:
  service-1:
    build: .
    image: servoplan:latest
    command: ["servoplan", "serve", "--host", "0.0.0.0", "--no-viewer", "--workers", "1"]
    environment: *servoplan-env
    ports:
      - "127.0.0.1:8000:8000"
    depends_on: *depends
    restart: unless-stopped

  service-2:
    image: servoplan:latest
    command: ["servoplan", "serve", "--host", "0.0.0.0", "--no-viewer", "--workers", "1"]
    environment: *servoplan-env
    ports:
      - "127.0.0.1:8001:8000"
    depends_on:
      <<: *depends
      service-1:
        condition: service_started
    restart: unless-stopped

  worker-1:
    image: servoplan:latest
    command: ["servoplan", "worker", "--concurrency", "1"]
    environment: *servoplan-env
    depends_on:
      <<: *depends
      service-1:
        condition: service_started
    stop_signal: SIGTERM           # drains: its running job goes back to the queue
    stop_grace_period: 30s
    healthcheck:                   # the image's check is the HTTP /health of a service: a worker checks its queue
      test: ["CMD", "python", "-c", "import os, redis; redis.Redis.from_url(os.environ['SERVOPLAN_QUEUE_URL']).ping()"]
      interval: 30s
      timeout: 5s
    restart: unless-stopped

  worker-2:
    image: servoplan:latest
    command: ["servoplan", "worker", "--concurrency", "1"]
    environment: *servoplan-env
    depends_on:
      <<: *depends
      service-1:
        condition: service_started
    stop_signal: SIGTERM
    stop_grace_period: 30s
    healthcheck:                   # the image's check is the HTTP /health of a service: a worker checks its queue
      test: ["CMD", "python", "-c", "import os, redis; redis.Redis.from_url(os.environ['SERVOPLAN_QUEUE_URL']).ping()"]
      interval: 30s
      timeout: 5s
    restart: unless-stopped

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes", "--save", ""]   # the queue survives a restart
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: servoplan
      POSTGRES_PASSWORD: servoplan
      POSTGRES_DB: servoplan
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U servoplan -d servoplan"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

volumes:
  redis-data:
  postgres-data:
