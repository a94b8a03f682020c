# mavform: the SITL fleet and the formation supervisor as two containers on a user-defined network, talking by
# service name (not loopback); optionally MAVProxy (profile "mavproxy"). See docs/gcs.md.
#
#   docker-compose up --build                                   # fleet + supervisor; GCS traffic -> docker host
#   GCS_HOST=mavproxy docker-compose --profile mavproxy up      # + MAVProxy in a container (attach to its console)
#
# Every address and port comes from an environment variable with the default shown (an .env file works too).
# The fleet's GCS link (and the supervisor's STATUSTEXT / NAMED_VALUE_FLOAT) go to ${GCS_HOST}:${GCS_PORT}; the
# name "gcs" is the docker host (extra_hosts: host-gateway), where QGroundControl listens on udp 14550.
# Vehicle k's GCS-link port (18570+k) is published on the host's loopback, for gcs_scripts/inject_fault.

x-image: &image
  build: .
  image: mavform:latest

services:
  supervisor:
    <<: *image
    command: ["mavform", "supervise",
              "--bind", "${SUPERVISOR_BIND:-0.0.0.0}",
              "--base-port", "${SUPERVISOR_PORT:-14540}",
              "--gcs", "${GCS_HOST:-gcs}:${GCS_PORT:-14550}",
              "--discover-timeout", "${DISCOVER_TIMEOUT_S:-120}",
              "--out", "${RUN_DIR:-/runs/supervise}"]
    stop_signal: SIGINT          # Ctrl-C: followers hold (LOITER), the run folder (metrics, figures) is written
    stop_grace_period: 60s
    extra_hosts: ["gcs:${GCS_IP:-host-gateway}"]
    volumes: ["runs:/runs"]
    networks: [mavnet]

  sitl:
    <<: *image
    command: ["mavform-sitl",
              "--bind", "${SITL_BIND:-0.0.0.0}",
              "--gcs", "${GCS_HOST:-gcs}:${GCS_PORT:-14550}",
              "--gcs-base-port", "${SITL_GCS_BASE_PORT:-18570}",
              "--sup-base-port", "${SITL_SUP_BASE_PORT:-14580}",
              "--sup-target", "${SUPERVISOR_HOST:-supervisor}:${SUPERVISOR_PORT:-14540}",
              "--speedup", "${SPEEDUP:-1}"]
    stop_signal: SIGINT
    depends_on: [supervisor]
    extra_hosts: ["gcs:${GCS_IP:-host-gateway}"]
    ports:
      - "${PUBLISH_HOST:-127.0.0.1}:${SITL_GCS_BASE_PORT:-18570}-${SITL_GCS_LAST_PORT:-18574}:${SITL_GCS_BASE_PORT:-18570}-${SITL_GCS_LAST_PORT:-18574}/udp"
    networks: [mavnet]

  mavproxy:
    <<: *image
    profiles: [mavproxy]
    command: ["/app/gcs_scripts/mavproxy_fleet",
              "--master", "udpin:0.0.0.0:${GCS_PORT:-14550}",
              "--log-dir", "${MAVPROXY_LOG_DIR:-/runs/mavproxy}",
              "--out", "udp:${QGC_HOST:-gcs}:${QGC_PORT:-14550}"]
    stdin_open: true             # docker attach <container> gives the MAVProxy console (vehicle N, param set ...)
    tty: true
    extra_hosts: ["gcs:${GCS_IP:-host-gateway}"]
    volumes: ["runs:/runs"]
    networks: [mavnet]

networks:
  mavnet:
    driver: bridge

volumes:
  runs:
