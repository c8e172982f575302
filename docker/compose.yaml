# The server, and optionally a reverse proxy and Prometheus (docs/deploy.md):
#   AVATAR_API_KEY=... docker compose -f docker/compose.yaml up                     # server only
#   AVATAR_API_KEY=... docker compose -f docker/compose.yaml --profile proxy --profile metrics up
name: style-avatar

services:
  avatar:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: style-avatar:cpu
    read_only: true            # the image writes only to /tmp
    tmpfs:
      - /tmp:size=256m
    environment:
      # listening on 0.0.0.0 needs keys; the server refuses to start without them
      AVATAR_API_KEYS: '["${AVATAR_API_KEY:?set AVATAR_API_KEY}"]'
      AVATAR_MAX_SESSIONS: "${AVATAR_MAX_SESSIONS:-auto}"
      AVATAR_ALLOWED_ORIGINS: '${AVATAR_ALLOWED_ORIGINS:-[]}'
      AVATAR_FORWARDED_ALLOW_IPS: "*"    # only the proxy can reach it on this network
      AVATAR_DRAIN_TIMEOUT_S: "30"
    # extra bundles, read-only: each sub-directory with a manifest.json is one more avatar
    # volumes:
    #   - ./bundles/my_avatar:/app/avatars/my_avatar:ro
    ports:
      - "127.0.0.1:8000:8000"
    stop_signal: SIGTERM
    stop_grace_period: 60s     # > drain 30 s + graceful shutdown 20 s
    deploy:
      resources:
        limits:
          cpus: "2"
          memory: 2g

  nginx:
    profiles: [proxy]
    image: ${NGINX_IMAGE:-nginx:1.27-alpine}   # any nginx whose config is /etc/nginx/nginx.conf
    depends_on: [avatar]
    read_only: true
    tmpfs:
      - /var/cache/nginx
      - /var/run
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8080:8080"

  prometheus:
    profiles: [metrics]
    image: prom/prometheus:v2.54.1
    depends_on: [avatar]
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "127.0.0.1:9090:9090"
