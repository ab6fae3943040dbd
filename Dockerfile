# EETC advisory service: `docker build -t eetc . && docker run -p 8000:8000 -v eetc-data:/data eetc`

FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
COPY pyproject.toml README.md requirements.lock ./
COPY schemas schemas
COPY solver solver
COPY service service
# A regular install at the locked versions (with the plan page's chart library, the PostgreSQL
# store and the batch engine): the bundled examples and the plan page travel as package data.
RUN python -m venv /opt/venv && /opt/venv/bin/pip install -c requirements.lock ".[view,postgres,cluster]"

FROM python:3.11-slim
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    EETC_HOST=0.0.0.0 \
    EETC_PORT=8000 \
    EETC_PLAN_STORE_PATH=/data/eetc-plans.sqlite3
RUN useradd --system --uid 10001 --no-create-home --home-dir /data eetc \
    && mkdir /data && chown eetc /data
COPY --from=build /opt/venv /opt/venv
WORKDIR /data
USER eetc
VOLUME /data
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('EETC_PORT', '8000') + '/health', timeout=4)"]
CMD ["eetc", "serve"]
