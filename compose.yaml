# Two replicas of the service on one PostgreSQL plan store, and a Dask cluster for batches:
#   docker compose up --build
# Replica 1 answers on localhost:8001, replica 2 on localhost:8002; a re-plan or a batch's
# progress is answered by either (put a load balancer in front in production). The password
# is an example: set POSTGRES_PASSWORD and EETC_STORE_URL from a secret outside a trial.
x-eetc: &eetc
  build: .
  image: eetc
  environment:
    EETC_STORE_URL: postgresql://eetc:eetc@db:5432/eetc
    EETC_BATCH_CLUSTER: tcp://scheduler:8786
    EETC_MAX_CONCURRENT_SOLVES: "2"
  depends_on:
    db:
      condition: service_healthy
    scheduler:
      condition: service_started
  healthcheck:
    # Readiness: the solver processes run and the shared store writes (/health is liveness).
    test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/ready', timeout=4)"]
    interval: 10s
    timeout: 5s
    start_period: 30s
    retries: 3
  restart: unless-stopped

services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: eetc
      POSTGRES_PASSWORD: eetc
      POSTGRES_DB: eetc
    volumes:
      - eetc-db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "eetc", "-d", "eetc"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  eetc-1:
    <<: *eetc
    ports: ["8001:8000"]

  eetc-2:
    <<: *eetc
    ports: ["8002:8000"]

  scheduler:
    image: eetc
    build: .
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    restart: unless-stopped

  worker:
    image: eetc
    build: .
    # One single-threaded worker process per core of its machine.
    command: ["dask", "worker", "tcp://scheduler:8786", "--nworkers", "auto", "--nthreads", "1", "--no-dashboard"]
    environment:
      OMP_NUM_THREADS: "1"
      OPENBLAS_NUM_THREADS: "1"
      MKL_NUM_THREADS: "1"
    depends_on:
      scheduler:
        condition: service_started
    restart: unless-stopped

volumes:
  eetc-db:
