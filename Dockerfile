# One image for the API, the Dask scheduler and the Dask workers (docker-compose.yml).
# The same package, at the same version, on every side: Dask refuses mismatched peers,
# and the workers unpickle the API's tasks.
FROM python:3.11-slim
# One BLAS thread per process: the solver's matrices are small, and threads only contend
# with the other worker processes of the machine.
ENV OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONUNBUFFERED=1 \
    VOI_SWEEP_DATA=/data
WORKDIR /app
COPY pyproject.toml README.md ./
COPY workers workers
COPY storage storage
COPY service service
COPY examples examples
# editable, so that `voi-sweep example paper` finds /app/examples; s3fs for a data root
# in a bucket (VOI_SWEEP_DATA=s3://bucket/prefix)
RUN pip install --no-cache-dir -e '.[s3]' && mkdir -p /data
VOLUME /data
EXPOSE 8000 8786 8787
CMD ["voi-sweep", "serve", "--host", "0.0.0.0", "--port", "8000"]
