# relnwm on Debian 12, headless: builds and runs the test suite (default) or the demo.
#   docker build -f docker/Dockerfile -t relnwm .
#   docker run --rm relnwm                      # all tests, as CI runs them
#   docker run --rm -p 127.0.0.1:8080:8080 relnwm bash docker/demo.sh --bind 0.0.0.0  # the main job
FROM debian:12
ENV DEBIAN_FRONTEND=noninteractive
WORKDIR /src
# the installer first, so the dependency layer is cached across source changes
COPY docker/install-deps.sh docker/apt-missing.sh docker/
COPY tests/web/package.json tests/web/package-lock.json tests/web/
RUN bash docker/install-deps.sh && rm -rf /var/lib/apt/lists/*
COPY . .
CMD ["bash", "docker/test.sh"]
