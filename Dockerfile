# servoplan HTTP planning service (+ viewer, served at /viewer/ on the service's port). Build: podman/docker build -t servoplan .
FROM python:3.12-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SERVOPLAN_DATA_DIR=/data \
    SERVOPLAN_PORT=8000 \
    SERVOPLAN_VIEWER_PORT=8080 \
    SERVOPLAN_CACHE_DIR=/opt/servoplan/cache \
    NUMBA_CACHE_DIR=/opt/servoplan/numba

# runtime libraries the native wheels link against (pinocchio/coal: OpenMP)
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/*

RUN groupadd --system --gid 10001 servoplan \
    && useradd --system --uid 10001 --gid servoplan --home-dir /home/servoplan --create-home servoplan \
    && mkdir -p /data && chown servoplan:servoplan /data

WORKDIR /src

# dependencies first (their layer survives source edits): the list is read from pyproject.toml
COPY pyproject.toml README.md ./
# (+ the 'scale' extra: Dramatiq/Redis and psycopg, so the same image runs `servoplan worker` in compose.yaml)
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; print('\n'.join(p['dependencies'] + p['optional-dependencies']['scale']))" \
        > /tmp/requirements.txt \
    && pip install --no-cache-dir -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

# the package itself (only its folders; tests, docs, tools and the benchmark data stay out, see .dockerignore)
COPY servoplan ./servoplan
COPY contract ./contract
COPY bench ./bench
COPY robot ./robot
COPY planners ./planners
COPY vision ./vision
COPY service ./service
COPY web ./web
RUN pip install --no-cache-dir --no-deps . \
    && rm -rf /src/build \
    && python -I -c "import pinocchio, coal, ompl, cv2, viser, servoplan.service.app"

# the default checker's compiled kernel, the Lazy PRM's kernels and compiled lane, and the embedded robots' sphere
# covers, made once here (a cold compile takes ~30 s and ~15 s, a mesh robot's cover seconds) rather than on the
# service's first requests; the service user owns them
RUN python -I -c "from servoplan.robot.checking.spheres import warm; warm(('hp20d', 'ur5', 'panda')); from servoplan.planners.lazy_prm import load_kernels; load_kernels()" \
    && chown -R 10001:10001 /opt/servoplan

USER 10001:10001
WORKDIR /home/servoplan
VOLUME ["/data"]
# the viewer (viser, SERVOPLAN_VIEWER_PORT) listens on the container's loopback only: it is reached through the
# service at :8000/viewer/, behind SERVOPLAN_API_KEY like every route but /health
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/health' % os.environ.get('SERVOPLAN_PORT', '8000'), timeout=4)"]

CMD ["servoplan", "serve", "--host", "0.0.0.0"]
