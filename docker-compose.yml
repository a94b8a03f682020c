# mavform: the SITL fleet and the formation supervisor as two containers on a user-defined network, talking by
# service name (not loopback); optionally MAVProxy (profile "mavproxy"). See docs/gcs.md.
#
#   docker-compose up --build                                   # fleet + supervisor; GCS traffic -> docker host
#   GCS_HOST=mavproxy docker-compose --profile mavproxy up      # + MAVProxy in a container (attach to its console)
#   docker-compose --profile campaign up --scale dask-worker=4  # a Dask cluster for `mavform campaign` (docs/campaigns.md):
#       mavform campaign --scheduler tcp://127.0.0.1:8786 --family paper --runs 1000 --out DIR   (from the host)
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

  # `mavform campaign --scheduler tcp://HOST:${DASK_SCHEDULER_PORT}`: the client talks only to the scheduler (the
  # scenario files and the table are written on the client's side); each worker is one single-threaded process
  # (scale with --scale dask-worker=N), all sharing one gains cache on the runs volume. The image needs the
  # `campaign` extra (dask[distributed], pyarrow): pip install ".[campaign]".
  dask-scheduler:
    <<: *image
    profiles: [campaign]
    command: ["dask", "scheduler",
              "--host", "${DASK_SCHEDULER_BIND:-0.0.0.0}",
              "--port", "${DASK_SCHEDULER_PORT:-8786}",
              "--dashboard-address", "${DASK_SCHEDULER_BIND:-0.0.0.0}:${DASK_DASHBOARD_PORT:-8787}"]
    stop_signal: SIGTERM
    ports:
      - "${PUBLISH_HOST:-127.0.0.1}:${DASK_SCHEDULER_PORT:-8786}:${DASK_SCHEDULER_PORT:-8786}"
      - "${PUBLISH_HOST:-127.0.0.1}:${DASK_DASHBOARD_PORT:-8787}:${DASK_DASHBOARD_PORT:-8787}"
    networks: [mavnet]

  dask-worker:
    <<: *image
    profiles: [campaign]
    command: ["dask", "worker",
              "tcp://${DASK_SCHEDULER_HOST:-dask-scheduler}:${DASK_SCHEDULER_PORT:-8786}",
              "--nthreads", "1",
              "--nworkers", "${DASK_WORKER_PROCESSES:-1}",
              "--no-dashboard"]
    stop_signal: SIGTERM
    depends_on: [dask-scheduler]
    environment:
      MAVFORM_CACHE_DIR: "${WORKER_CACHE_DIR:-/runs/gains-cache}"
      OPENBLAS_NUM_THREADS: "1"
      OMP_NUM_THREADS: "1"
    volumes: ["runs:/runs"]
    networks: [mavnet]

networks:
  mavnet:
    driver: bridge

volumes:
  runs:
