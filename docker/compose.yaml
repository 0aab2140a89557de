# docker compose -f docker/compose.yaml run --rm test   # all tests
# docker compose -f docker/compose.yaml run --rm demo   # the main job
services:
  test:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["bash", "docker/test.sh"]
  demo:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    # inside the container the server must listen on every interface; the host sees it on loopback only
    command: ["bash", "docker/demo.sh", "--bind", "0.0.0.0"]
    ports:
      - "127.0.0.1:8080:8080"
    environment:
      - RELNWM_TOKEN
