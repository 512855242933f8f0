# docker compose up --build  (or podman-compose): the service on 127.0.0.1:8000, the viewer on :8080
services:
  servoplan:
    build: .
    image: servoplan:latest
    ports:
      - "127.0.0.1:8000:8000"
      - "127.0.0.1:8080:8080"
    environment:
      SERVOPLAN_WORKERS: "2"
      # SERVOPLAN_API_KEY: "change-me-please"   # then every route but /health needs 'Authorization: Bearer ...'
    volumes:
      - servoplan-data:/data
    restart: unless-stopped

volumes:
  servoplan-data:
