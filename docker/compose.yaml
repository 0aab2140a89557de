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
    command: ["bash", "docker/demo.sh"]
    environment:
      - RELNWM_ENCODER_WEIGHTS
