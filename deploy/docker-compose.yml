# A coordinator and N rollout workers on one Docker host (or podman-compose).
#   deploy/gen-secrets.sh                       # token, CA and certificate in deploy/secrets/
#   docker compose -f deploy/docker-compose.yml up -d --build --scale worker=4
#   RPGPE_WORKERS=4 podman-compose -f deploy/docker-compose.yml up -d   # 1.0.3 ignores --scale
# deploy/container-test.sh runs this file under podman-compose (deploy/README.md).
# Only the coordinator's gRPC port is published, on 127.0.0.1. Every connection is TLS with
# the bearer token (the daemons refuse a token without TLS beyond loopback); the CA and the
# one certificate come from deploy/gen-secrets.sh. deploy/README.md has the details.
name: rpgpe

x-rpgpe: &rpgpe
  image: ${RPGPE_IMAGE:-rpgpe:latest}
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  read_only: true
  tmpfs:
    - /tmp
  cap_drop:
    - ALL
  security_opt:
    - no-new-privileges:true
  stop_grace_period: 30s
  secrets:
    - rpgpe_token
    - rpgpe_ca
    - rpgpe_tls_cert
    - rpgpe_tls_key

services:
  coordinator:
    <<: *rpgpe
    command:
      - rpgpe-coordinator
      - --listen
      - 0.0.0.0:50051
      - --db
      - /var/lib/rpgpe/jobs.db
      - --auth-token-file
      - /run/secrets/rpgpe_token
      - --tls-cert
      - /run/secrets/rpgpe_tls_cert
      - --tls-key
      - /run/secrets/rpgpe_tls_key
      - --tls-ca
      - /run/secrets/rpgpe_ca
      - --health-listen
      - 0.0.0.0:8081
    volumes:
      - rpgpe-data:/var/lib/rpgpe
    ports:
      # RPGPE_PUBLISH: where the host reaches the coordinator (HOST_IP:PORT).
      - "${RPGPE_PUBLISH:-127.0.0.1:50051}:50051"
    # The image has no gRPC health client: this only checks that the health listener accepts
    # connections (bash's /dev/tcp), which it does once the daemon is serving. The string form
    # (CMD-SHELL): podman-compose 1.0.3 consumes a list form's "CMD" in place, so the second
    # replica of a service gets a broken healthcheck.
    healthcheck:
      test: "bash -c 'exec 3<>/dev/tcp/127.0.0.1/8081'"
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 5s

  worker:
    <<: *rpgpe
    # Workers dial the coordinator (a worker session) and listen on nothing but the health
    # port, so `--scale worker=N` just works. Its name defaults to the container's host name
    # and pid.
    command:
      - rpgpe-worker
      - --coordinator
      - coordinator:50051
      - --threads
      - ${RPGPE_WORKER_THREADS:-0}
      - --auth-token-file
      - /run/secrets/rpgpe_token
      - --tls-cert
      - /run/secrets/rpgpe_tls_cert
      - --tls-key
      - /run/secrets/rpgpe_tls_key
      - --tls-ca
      - /run/secrets/rpgpe_ca
      - --tls-server-name
      - rpgpe-coordinator
      - --health-listen
      - 0.0.0.0:8081
    # RPGPE_WORKERS (default 2) for podman-compose, which reads deploy.replicas but ignores
    # --scale; docker compose's --scale overrides it.
    deploy:
      replicas: ${RPGPE_WORKERS:-2}
    depends_on:
      coordinator:
        condition: service_healthy
    healthcheck:
      test: "bash -c 'exec 3<>/dev/tcp/127.0.0.1/8081'"
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 5s

secrets:
  rpgpe_token:
    file: ${RPGPE_SECRETS:-./secrets}/token
  rpgpe_ca:
    file: ${RPGPE_SECRETS:-./secrets}/ca.crt
  rpgpe_tls_cert:
    file: ${RPGPE_SECRETS:-./secrets}/tls.crt
  rpgpe_tls_key:
    file: ${RPGPE_SECRETS:-./secrets}/tls.key

volumes:
  rpgpe-data:
