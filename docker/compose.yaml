# The bundled SITL vehicle and the offboard process, two containers on one network.
#   docker compose -f docker/compose.yaml up
# The SITL sends its telemetry to the offboard service (port 14540, as PX4 SITL does).
services:
  sitl:
    build: {context: .., dockerfile: docker/Dockerfile}
    entrypoint: ["flmpc"]
    command: ["sitl", "--airframe", "sih-quadx", "--host", "offboard", "--api-port", "14540"]
  offboard:
    build: {context: .., dockerfile: docker/Dockerfile}
    depends_on: [sitl]
    entrypoint: ["flmpc"]
    command: ["offboard", "--connect", "udpin://0.0.0.0:14540", "helix-sih", "--out", "/home/flmpc/runs/helix-sih"]
    volumes: ["./runs:/home/flmpc/runs"]
