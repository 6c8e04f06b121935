# demcal: the API service and the worker share this image (compose.yaml starts both).
#   docker build -f docker/Dockerfile -t demcal .
#   docker run -p 127.0.0.1:8000:8000 -e DEMCAL_API_TOKEN=change-me -v demcal-data:/data demcal
#   (API + 2 local workers; `demcal serve` refuses 0.0.0.0 without a token unless --allow-open)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    DEMCAL_DB_PATH=/data/demcal.sqlite \
    DEMCAL_DATA_DIR=/data/files \
    NUMBA_CACHE_DIR=/data/numba-cache \
    MPLBACKEND=Agg

WORKDIR /app
COPY pyproject.toml README.md ./
COPY engine ./engine
COPY service ./service
COPY worker ./worker
RUN pip install --upgrade pip setuptools wheel && pip install .

RUN useradd --create-home --uid 1000 demcal && mkdir -p /data && chown demcal /data
USER demcal
VOLUME ["/data"]
EXPOSE 8000

# Inside a container the API must listen on all interfaces to be reachable through the
# published port; set DEMCAL_API_TOKEN to protect the write endpoints.
CMD ["demcal", "serve", "--host", "0.0.0.0", "--port", "8000"]
