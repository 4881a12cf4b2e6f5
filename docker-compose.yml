# The service on a Dask cluster of separate processes, one image for all:
#
#     docker compose up -d --build --scale worker=4
#
# http://localhost:8000 is the API and its page; http://localhost:8787 is Dask's dashboard.
# The API needs the scheduler only to run sweeps: it starts without one, waits for it, and
# a sweep whose scheduler is gone longer than VOI_SWEEP_SCHEDULER_TIMEOUT fails with that
# reason (POST /sweeps/{id}/retry resumes it). Workers exit when they lose the scheduler;
# their restart policy brings them back to the new one.
#
# (No Docker engine runs in CI: tests/test_deployment.py checks this file against the code,
# and tests/test_drills.py runs the same topology as separate processes on loopback.)
services:
  scheduler:
    build: .
    image: voi-sweep
    command: dask scheduler --host 0.0.0.0 --port 8786 --dashboard-address :8787
    ports: ["8787:8787"]
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8787/health', timeout=5)"]
      interval: 10s
      timeout: 6s
      retries: 3
      start_period: 20s

  worker:
    image: voi-sweep
    depends_on:
      scheduler: {condition: service_healthy}
    command: dask worker tcp://scheduler:8786 --nthreads 1 --nworkers 1 --memory-limit 4GiB
    environment:
      VOI_SWEEP_DATA: /data
    volumes: ["data:/data"]
    restart: unless-stopped
    deploy:
      replicas: 2

  # Two API processes on port 8000 (--workers; VOI_SWEEP_API_WORKERS): the one holding the
  # data root's lock coordinates the sweeps, both serve reads and take submissions (the
  # registry hands them to the coordinator within 0.5 s). Killed, the coordinator is
  # replaced within seconds by the other, which resumes its sweeps. One api container per
  # data root: scale reads with --workers, cells with worker replicas.
  api:
    image: voi-sweep
    depends_on:
      scheduler: {condition: service_healthy}
    command: voi-sweep serve --host 0.0.0.0 --port 8000 --workers 2
    environment:
      DASK_SCHEDULER_ADDRESS: tcp://scheduler:8786
      VOI_SWEEP_DATA: /data
      VOI_SWEEP_MAX_RUNNING: "2"
      VOI_SWEEP_SCHEDULER_TIMEOUT: "120"
      # Host names the API answers besides localhost: "api" for the other containers
      # (http://api:8000); add the names it is reached by from elsewhere
      VOI_SWEEP_ALLOWED_HOSTS: api
    ports: ["8000:8000"]
    volumes: ["data:/data"]
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=5)"]
      interval: 10s
      timeout: 6s
      retries: 3
      start_period: 30s

  # A one-off batch run on the same cluster: docker compose run --rm sweep
  sweep:
    image: voi-sweep
    profiles: ["batch"]
    depends_on:
      scheduler: {condition: service_healthy}
    command: voi-sweep run examples/paper.json --out /data/runs
    environment:
      DASK_SCHEDULER_ADDRESS: tcp://scheduler:8786
      VOI_SWEEP_DATA: /data
    volumes: ["data:/data"]

volumes:
  data:
