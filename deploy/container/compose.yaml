# A shore station in one compose project: the zenohd router with the ACL and
# TLS config, the diagnosis service, and a soak-test simulator as auv-1.
# Each container mounts only its own credentials, file by file, read-only:
# the router its password dictionary and server certificate, the service
# and the simulator their client identity (user, password) and certificate.
# The CA's private key is never mounted; the image holds no secret.
#
# Before `docker compose -f deploy/container/compose.yaml up`, next to this
# file (all of it kept out of images by .containerignore):
#   deploy/pki/gen-test-pki.sh deploy/container/pki          # test certificates (ROUTER_SANS=DNS:router,...)
#   mkdir -p deploy/container/secrets
#   cp deploy/zenoh/credentials.txt.example deploy/container/secrets/credentials.txt
#   cp deploy/zenoh/service-client.json5 deploy/zenoh/vehicle-auv-1-client.json5 deploy/container/secrets/
# and change every password: in secrets/credentials.txt (the router's
# dictionary, `user:password`) and in the matching client file
# (transport.auth.usrpwd.password). A changed password reaches each process
# through its own mounted file at its next start: `docker compose up -d`
# restarts the containers whose files changed; nothing is rebuilt.
name: fleetdiag

services:
  router:
    image: docker.io/eclipse/zenoh:1.10.2
    command: ["-c", "/etc/fleetdiag/zenoh/router.json5"]
    volumes:
      - ../zenoh/router.json5:/etc/fleetdiag/zenoh/router.json5:ro
      - ./secrets/credentials.txt:/etc/fleetdiag/zenoh/credentials.txt:ro
      - ./pki/ca.pem:/etc/fleetdiag/pki/ca.pem:ro
      - ./pki/router.pem:/etc/fleetdiag/pki/router.pem:ro
      - ./pki/router-key.pem:/etc/fleetdiag/pki/router-key.pem:ro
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
      - ./secrets/service-client.json5:/etc/fleetdiag/zenoh/service-client.json5:ro
      - ./pki/ca.pem:/etc/fleetdiag/pki/ca.pem:ro
      - ./pki/fleetdiag.pem:/etc/fleetdiag/pki/fleetdiag.pem:ro
      - ./pki/fleetdiag-key.pem:/etc/fleetdiag/pki/fleetdiag-key.pem:ro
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
      - ./secrets/vehicle-auv-1-client.json5:/etc/fleetdiag/zenoh/vehicle-auv-1-client.json5:ro
      - ./pki/ca.pem:/etc/fleetdiag/pki/ca.pem:ro
      - ./pki/auv-1.pem:/etc/fleetdiag/pki/auv-1.pem:ro
      - ./pki/auv-1-key.pem:/etc/fleetdiag/pki/auv-1-key.pem:ro
    depends_on: [service]
    restart: "no"
