# Several API replicas behind nginx: an override of compose.yaml (PostgreSQL, as there).
#
#   docker compose -f docker/compose.yaml -f docker/compose.replicas.yaml up -d --build
#   curl http://127.0.0.1:8000/readyz                      # through the proxy
#
# compose.yaml publishes the API through nginx only (the `proxy` service; its address is the
# one the API trusts for X-Forwarded-For), so the replicas clash on no port. Each replica runs
# `serve --workers 2`; nginx (docker/nginx.conf) spreads the requests over every worker of every
# replica. nginx looks the replicas up when it starts: after changing their number,
# `docker compose ... restart proxy`. See docs/operations.md.
services:
  api:
    deploy:
      replicas: 3
