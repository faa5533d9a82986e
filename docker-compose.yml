# The multi-process demo, secured: a keystore made once into a volume, a Zenoh hub that speaks
# mutual TLS and enforces the world's access control, the coordinator and 10 agent processes, all
# connected by explicit endpoints (Docker has no UDP multicast). Run it with `docker compose up`;
# the coordinator writes its result and event record to ./results/compose/.
#
# Each service mounts its own enclave of the keystore only (a volume subpath, Docker Engine 26+):
# its certificate and key, the CA certificate and the access control. No service but `keys` sees
# another's private key or the CA's, so a compromised robot can neither speak for another nor
# issue itself a certificate.
#
# Services find the hub by its service name (its certificate answers to "hub"); in the project's
# own test each command runs as a local process with the hub at 127.0.0.1 instead.

x-agent: &agent
  image: karma-dmapf:latest
  depends_on:
    keys: {condition: service_completed_successfully}
    hub: {condition: service_started}
  restart: "no"

services:
  # one enclave per process and the access control (kept if the volume has them)
  keys:
    build: {context: ., target: runtime}
    image: karma-dmapf:latest
    command: ["karma-keystore", "create", "/keystore", "--world", "demo", "--agents", "10", "--exist-ok"]
    volumes: ["keys:/keystore"]
    restart: "no"

  hub:
    image: karma-dmapf:latest
    depends_on:
      keys: {condition: service_completed_successfully}
    command: ["karma-hub", "--listen", "tls/0.0.0.0:7447", "--world", "demo", "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/hub}}

  coordinator:
    image: karma-dmapf:latest
    depends_on:
      keys: {condition: service_completed_successfully}
      hub: {condition: service_started}
    # journaled: if the coordinator dies, Docker starts it again and it resumes the run
    restart: on-failure
    command: ["karma-coordinator", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys",
              "--policy", "karma", "--grid", "5", "--agents", "10", "--ticks", "100", "--seed", "41",
              "--json", "/results/result.json", "--events", "/results/events.jsonl",
              "--journal", "/results/journal.jsonl", "--resume", "--progress"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/coordinator}}
      - ./results/compose:/results

  agent-1:
    <<: *agent
    command: ["karma-agent", "--id", "1", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-1}}

  agent-2:
    <<: *agent
    command: ["karma-agent", "--id", "2", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-2}}

  agent-3:
    <<: *agent
    command: ["karma-agent", "--id", "3", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-3}}

  agent-4:
    <<: *agent
    command: ["karma-agent", "--id", "4", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-4}}

  agent-5:
    <<: *agent
    command: ["karma-agent", "--id", "5", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-5}}

  agent-6:
    <<: *agent
    command: ["karma-agent", "--id", "6", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-6}}

  agent-7:
    <<: *agent
    command: ["karma-agent", "--id", "7", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-7}}

  agent-8:
    <<: *agent
    command: ["karma-agent", "--id", "8", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-8}}

  agent-9:
    <<: *agent
    command: ["karma-agent", "--id", "9", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-9}}

  agent-10:
    <<: *agent
    command: ["karma-agent", "--id", "10", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/agent-10}}

  # The viewer: subscribes to the world's keys and writes a Rerun recording (or serves it live:
  # replace --record by --serve). It alone uses the "viewer" build target with the Rerun extra.
  # Start it with: docker compose --profile viz up
  viewer:
    build: {context: ., target: viewer}
    image: karma-dmapf-viewer:latest
    profiles: ["viz"]
    depends_on:
      keys: {condition: service_completed_successfully}
      hub: {condition: service_started}
    command: ["karma-viz", "--world", "demo", "--mode", "client", "--connect", "tls/hub:7447",
              "--keystore", "/keys", "--record", "/results/live.rrd"]
    volumes:
      - {type: volume, source: keys, target: /keys, read_only: true, volume: {subpath: enclaves/viewer}}
      - ./results/compose:/results

volumes:
  keys:
