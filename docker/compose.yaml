# The tcgen job API, a Ray head and two Ray workers, all on one shared volume at /data
# (every node must see a job's directory at the same path: tasks write their shards there).
#
#   openssl rand -hex 16 > docker/tcgen_token      # the API's bearer token
#   openssl rand -hex 32 > docker/ray_token        # Ray's cluster token (token authentication)
#   chmod 644 docker/*_token                       # read by uid 1000 inside the containers
#   docker compose -f docker/compose.yaml up --build
#   curl -s -H "Authorization: Bearer $(cat docker/tcgen_token)" localhost:8000/v1/jobs
#
# The API listens on the host's loopback only; publish it wider behind TLS. Scale the workers
# with `docker compose -f docker/compose.yaml up --scale ray-worker=4`.
name: tcgen

x-tcgen: &tcgen
  image: tcgen:0.1.0
  build:  # every service names it, so none tries to pull tcgen:0.1.0 from a registry
    context: ..
    dockerfile: docker/tcgen.Dockerfile
  init: true  # reaps the processes Ray and the worker pool start
  shm_size: 1gb  # Ray's object store lives in /dev/shm (Docker's default is 64 MB)
  volumes:
    - data:/data
  secrets:
    - ray_token
  environment:
    RAY_USAGE_STATS_ENABLED: "0"
    RAY_AUTH_MODE: token
    RAY_AUTH_TOKEN_PATH: /run/secrets/ray_token

services:
  ray-head:
    <<: *tcgen
    # No tasks on the head (num-cpus 0): it schedules, the workers generate.
    entrypoint:
      - ray
      - start
      - --head
      - --block
      - --port=6379
      - --num-cpus=0
      - --disable-usage-stats
    healthcheck:
      test: ["CMD", "ray", "status", "--address", "ray-head:6379"]
      interval: 5s
      timeout: 20s
      retries: 12
      start_period: 10s

  ray-worker:
    <<: *tcgen
    entrypoint: ["ray", "start", "--address=ray-head:6379", "--block"]
    deploy:
      replicas: 2
    depends_on:
      ray-head:
        condition: service_healthy

  api:
    <<: *tcgen
    # A Ray driver must run on a Ray node: join as one with no CPUs (so no tasks land here),
    # then serve with the cluster as the backend.
    entrypoint:
      - bash
      - -c
      - >-
        ray start --address=ray-head:6379 --num-cpus=0 --disable-usage-stats &&
        exec tcgen serve --data /data --host 0.0.0.0 --port 8000
        --token-file /run/secrets/tcgen_token --backend ray --ray-address auto
    secrets:
      - ray_token
      - tcgen_token
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      ray-head:
        condition: service_healthy
      ray-worker:
        condition: service_started
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 30s

secrets:
  tcgen_token:
    file: ./tcgen_token
  ray_token:
    file: ./ray_token

volumes:
  data:
