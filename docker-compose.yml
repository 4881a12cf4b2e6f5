# Scheduler + workers + a sweep run on one image, with a shared volume for the data.
# (Not run in CI: the test suite starts the same topology as separate `dask scheduler`,
# `dask worker` and `voi-sweep run --scheduler` processes on loopback.)
services:
  scheduler:
    build: .
    image: voi-sweep
    command: dask scheduler --host 0.0.0.0 --port 8786 --dashboard-address :8787
    ports: ["8787:8787"]
  worker:
    image: voi-sweep
    depends_on: [scheduler]
    command: dask worker tcp://scheduler:8786 --nthreads 1 --nworkers 2
    volumes: ["data:/data"]
    deploy:
      replicas: 1
  sweep:
    image: voi-sweep
    depends_on: [worker]
    environment:
      DASK_SCHEDULER_ADDRESS: tcp://scheduler:8786
      VOI_SWEEP_DATA: /data
    command: voi-sweep run examples/paper.json
    volumes: ["data:/data"]
volumes:
  data:
