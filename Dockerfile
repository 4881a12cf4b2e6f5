# One image for the Dask scheduler, the workers and the sweep runner.
FROM python:3.11-slim
ENV OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONUNBUFFERED=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY workers workers
COPY storage storage
COPY service service
COPY examples examples
RUN pip install --no-cache-dir -e .
