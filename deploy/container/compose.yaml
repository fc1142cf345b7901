# A shore station in one compose project: the zenohd router with the ACL and
# TLS config, the diagnosis service, and a soak-test simulator as auv-1.
# Before `docker compose -f deploy/container/compose.yaml up`:
#   deploy/pki/gen-test-pki.sh deploy/container/pki          # test certificates
#   cp deploy/zenoh/credentials.txt.example deploy/container/credentials.txt   # then change the passwords
# The router's certificate must name "router" (ROUTER_SANS=DNS:router,... when generating).
name: fleetdiag

services:
  router:
    image: docker.io/eclipse/zenoh:1.10.2
    command: ["-c", "/etc/fleetdiag/zenoh/router.json5"]
    volumes:
      - ../zenoh/router.json5:/etc/fleetdiag/zenoh/router.json5:ro
      - ./credentials.txt:/etc/fleetdiag/zenoh/credentials.txt:ro
      - ./pki:/etc/fleetdiag/pki:ro
    ports:
      - "7447:7447/udp"   # QUIC is UDP
    restart: on-failure

  service:
    build:
      context: ../..
      dockerfile: deploy/container/Containerfile
    image: fleetdiag:latest
    command: ["run", "--config", "/etc/fleetdiag/service/fleetdiag.toml", "--connect", "quic/router:7447?multistream=0"]
    volumes:
      - ./pki:/etc/fleetdiag/pki:ro
    depends_on: [router]
    stop_signal: SIGTERM
    stop_grace_period: 15s
    restart: on-failure
    # service.realtime_priority = 10 (SCHED_FIFO): allowed by this limit.
    ulimits:
      rtprio: 10

  simulator:
    image: fleetdiag:latest
    entrypoint: ["/usr/local/bin/fleetdiag-sim"]
    command: ["run", "--scenario", "/etc/fleetdiag/sim/soak.toml", "--duration", "10m",
              "--zenoh-config", "/etc/fleetdiag/zenoh/vehicle-auv-1-client.json5",
              "--connect", "quic/router:7447?multistream=0"]
    volumes:
      - ./pki:/etc/fleetdiag/pki:ro
    depends_on: [service]
    restart: "no"
