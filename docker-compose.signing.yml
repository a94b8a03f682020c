# MAVLink 2 signing for the compose deployment (docs/security.md): an overlay on docker-compose.yml.
#
#   mkdir -p keys && mavform keygen --out keys/fleet.key          # or: docker-compose run --rm supervisor mavform keygen ...
#   docker-compose -f docker-compose.yml -f docker-compose.signing.yml up --build
#
# The key directory is bind-mounted (read-write, so that the signing timestamp survives a restart in
# keys/fleet.key.ts) into both containers; the commands are those of docker-compose.yml plus --signing-key.
# A read-only mount (a compose secret at /run/secrets/...) works too: then a restart relies on the wall clock.

services:
  supervisor:
    command: ["mavform", "supervise",
              "--bind", "${SUPERVISOR_BIND:-0.0.0.0}",
              "--base-port", "${SUPERVISOR_PORT:-14540}",
              "--gcs", "${GCS_HOST:-gcs}:${GCS_PORT:-14550}",
              "--discover-timeout", "${DISCOVER_TIMEOUT_S:-120}",
              "--out", "${RUN_DIR:-/runs/supervise}",
              "--signing-key", "/keys/${SIGNING_KEY_NAME:-fleet.key}"]
    volumes: ["runs:/runs", "${SIGNING_KEY_DIR:-./keys}:/keys"]

  sitl:
    command: ["mavform-sitl",
              "--bind", "${SITL_BIND:-0.0.0.0}",
              "--gcs", "${GCS_HOST:-gcs}:${GCS_PORT:-14550}",
              "--gcs-base-port", "${SITL_GCS_BASE_PORT:-18570}",
              "--sup-base-port", "${SITL_SUP_BASE_PORT:-14580}",
              "--sup-target", "${SUPERVISOR_HOST:-supervisor}:${SUPERVISOR_PORT:-14540}",
              "--speedup", "${SPEEDUP:-1}",
              "--signing-key", "/keys/${SIGNING_KEY_NAME:-fleet.key}",
              "--gcs-signing", "${GCS_SIGNING:-watch}"]
    volumes: ["${SIGNING_KEY_DIR:-./keys}:/keys"]
