# driftloc fleet service: API, job worker, rebuild watcher, zenoh gateway and forwarder sharing one PostgreSQL,
# and a zenoh router the drifters and the gateway connect to. See docs/operations.md.
#
#   docker/zenoh/make-certs.sh docker/zenoh/secrets zenoh localhost HOST  # once: the router's TLS
#   docker/zenoh/add-user.sh docker/zenoh/secrets gateway                 # once per zenoh identity
#   docker/zenoh/add-user.sh docker/zenoh/secrets drifter-7 --drifter     # per drifter: its user and rule
#   export COMPOSE_PROJECT_NAME=driftloc      # the project (volumes driftloc_pgdata, ...), or -p driftloc
#   docker compose -f docker/compose.yaml up -d --build
#   curl http://127.0.0.1:8000/readyz          # through nginx (proxy), the only published HTTP port
#   cp new-forecast.nc docker/forecasts/      # the watcher queues its rebuild within the hour
#
# Every driftloc service runs the same image with another `driftloc-service` command.
# No top-level `name:`: Debian's docker-compose 1.29 refuses it (CI validates this file with
# `docker-compose config`), so the project name comes from COMPOSE_PROJECT_NAME or -p.

x-driftloc: &driftloc
  image: driftloc:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  environment: &driftloc-env
    DRIFTLOC_DATABASE_URL: postgresql+psycopg://driftloc:driftloc@postgres:5432/driftloc
    DRIFTLOC_MODEL_DIR: /data/models
    DRIFTLOC_FORECAST_DIR: /data/forecasts
    DRIFTLOC_ZENOH_MODE: client
    DRIFTLOC_ZENOH_CONNECT: tls/zenoh:7447
    DRIFTLOC_ZENOH_SCOUTING: "false"
  volumes:
    - models:/data/models
    - ${DRIFTLOC_FORECASTS:-./forecasts}:/data/forecasts:ro
  depends_on: &after-migrate
    postgres:
      condition: service_healthy
    migrate:
      condition: service_completed_successfully

services:
  postgres:
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: driftloc
      POSTGRES_PASSWORD: driftloc
      POSTGRES_DB: driftloc
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U driftloc -d driftloc"]
      interval: 5s
      timeout: 3s
      retries: 30

  zenoh:
    # the router (zenohd); keep it on the same 1.x release as the eclipse-zenoh Python package.
    # Secured by docker/zenoh/router.json5: TLS only, user/password, access rules per identity
    # (docs/operations.md, "Security"). It runs DIR/router.json5, which add-user.sh writes from
    # that template with one rule per drifter; it, the certificate, key and users.txt are the
    # operator's, in DRIFTLOC_ZENOH_SECRETS (default docker/zenoh/secrets, never committed).
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["-c", "/zenoh/secrets/router.json5"]  # the image runs zenohd with these arguments
    volumes:
      - ${DRIFTLOC_ZENOH_SECRETS:-./zenoh/secrets}:/zenoh/secrets:ro
    ports:
      - "7447:7447"  # drifters connect here: driftloc-service send-log --zenoh tls/HOST:7447

  migrate:
    # one shot: create or update the schema, register the shipped sample model if none is
    <<: *driftloc
    restart: "no"
    command: ["driftloc-service", "migrate", "--sample"]
    volumes:
      - models:/data/models
    depends_on:
      postgres:
        condition: service_healthy

  api:
    # published through the proxy only; the image's HEALTHCHECK polls /healthz
    <<: *driftloc
    command: ["driftloc-service", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    environment:
      <<: *driftloc-env
      # uvicorn trusts X-Forwarded-For from the proxy's address only: the failure limiter then
      # counts each client at its own address, not every client at the proxy's (docs/operations.md)
      FORWARDED_ALLOW_IPS: 172.30.240.10

  proxy:
    # nginx in front of the API (docker/nginx.conf): TLS would terminate here; more API replicas
    # with docker/compose.replicas.yaml. Its fixed address is the one the API trusts.
    image: nginx:1.27
    restart: unless-stopped
    ports:
      - "8000:8000"
    volumes:
      - ./nginx.conf:/etc/nginx/conf.d/default.conf:ro
    depends_on:
      - api
    networks:
      default:
        ipv4_address: 172.30.240.10

  worker:
    # claims and runs rebuild jobs; scale out with `docker compose up -d --scale worker=3`
    <<: *driftloc
    command: ["driftloc-service", "worker"]
    environment:
      <<: *driftloc-env
      DRIFTLOC_DASK_WORKERS: "2"
    healthcheck:
      disable: true  # no HTTP server here; a dead worker's jobs are retried by another

  watcher:
    # queues a rebuild for each new forecast file; the workers run them
    <<: *driftloc
    command: ["driftloc-service", "rebuild", "--watch", "/data/forecasts", "--every", "1h", "--queue-only"]
    healthcheck:
      disable: true

  gateway:
    <<: *driftloc
    command: ["driftloc-service", "gateway", "--id", "gateway-1"]
    environment:
      <<: *driftloc-env
      DRIFTLOC_ZENOH_USER: gateway
      DRIFTLOC_ZENOH_PASSWORD_FILE: /run/zenoh/gateway.password
      DRIFTLOC_ZENOH_ROOT_CA: /run/zenoh/ca.pem
    volumes:
      - models:/data/models
      - ${DRIFTLOC_FORECASTS:-./forecasts}:/data/forecasts:ro
      # readable by the image's user (uid 10001): see docs/operations.md, "Security"
      - ${DRIFTLOC_ZENOH_SECRETS:-./zenoh/secrets}/gateway.password:/run/zenoh/gateway.password:ro
      - ${DRIFTLOC_ZENOH_SECRETS:-./zenoh/secrets}/ca.pem:/run/zenoh/ca.pem:ro
    depends_on:
      <<: *after-migrate
      zenoh:
        condition: service_started
    healthcheck:
      disable: true  # drifters see it by its liveliness token driftloc/gateways/gateway-1

  forwarder:
    # track summaries and events to the webhooks and MQTT broker set in the environment of the
    # shell running compose (`set -a && . docker/forwarding.env && set +a`; docs/operations.md):
    # a variable listed without a value is passed on when set there and left out when not, so
    # without any the forwarder only marks the logs
    <<: *driftloc
    command: ["driftloc-service", "forward"]
    environment:
      <<: *driftloc-env
      DRIFTLOC_FORWARD_WEBHOOKS:
      DRIFTLOC_FORWARD_MQTT_URL:
      DRIFTLOC_FORWARD_MQTT_TOPIC_PREFIX:
      DRIFTLOC_FORWARD_MQTT_EVENTS:
      DRIFTLOC_FORWARD_MQTT_QOS:
      DRIFTLOC_FORWARD_INTERVAL_S:
      DRIFTLOC_FORWARD_TIMEOUT_S:
      DRIFTLOC_FORWARD_RETRY_BASE_S:
      DRIFTLOC_FORWARD_RETRY_MAX_S:
      DRIFTLOC_FORWARD_MAX_ATTEMPTS:
      DRIFTLOC_FORWARD_KEEP_DELIVERED_S:
    healthcheck:
      disable: true  # its state is GET /forwarding

volumes:
  pgdata:
  models:

networks:
  default:
    # a fixed subnet for the proxy's fixed address (FORWARDED_ALLOW_IPS of the api); change both
    # if it clashes with a network of the host
    ipam:
      config:
        - subnet: 172.30.240.0/24
