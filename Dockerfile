# One image for the fleet (mavform-sitl), the supervisor (mavform supervise), the GCS scripts (MAVProxy) and the
# campaign's Dask scheduler and workers (the campaign extra: dask.distributed, pyarrow).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 MPLBACKEND=Agg

WORKDIR /app
COPY pyproject.toml README.md* ./
COPY mavform ./mavform
COPY sitl ./sitl
RUN pip install ".[campaign]" "mavproxy>=1.8.70"
COPY gcs_scripts ./gcs_scripts

RUN useradd --create-home --uid 1000 mavform && mkdir -p /runs && chown mavform /runs
USER mavform
VOLUME ["/runs"]

# supervisor 14540+k, GCS 14550, vehicles' supervisor links 14580+k and GCS links 18570+k (DESIGN §4)
EXPOSE 14540-14549/udp 14550/udp 14580-14589/udp 18570-18579/udp
# Dask scheduler (campaigns) and its dashboard
EXPOSE 8786/tcp 8787/tcp

CMD ["mavform", "--help"]
