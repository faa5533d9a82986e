# The multi-process demo: a Zenoh hub, the coordinator and 10 agent processes, connected by
# explicit endpoints (Docker has no UDP multicast). Run it with `docker compose up`; the
# coordinator writes its result and event record to ./results/compose/.
#
# Services find the hub by its service name; in the project's own test each command runs as a
# local process with the hub at 127.0.0.1 instead.

x-agent: &agent
  image: karma-dmapf:latest
  depends_on: [hub]
  restart: "no"

services:
  hub:
    build: {context: ., target: runtime}
    image: karma-dmapf:latest
    command: ["karma-hub", "--listen", "tcp/0.0.0.0:7447"]

  coordinator:
    image: karma-dmapf:latest
    depends_on: [hub]
    # journaled: if the coordinator dies, Docker starts it again and it resumes the run
    restart: on-failure
    command: ["karma-coordinator", "--world", "demo", "--connect", "tcp/hub:7447",
              "--policy", "karma", "--grid", "5", "--agents", "10", "--ticks", "100", "--seed", "41",
              "--json", "/results/result.json", "--events", "/results/events.jsonl",
              "--journal", "/results/journal.jsonl", "--resume", "--progress"]
    volumes: ["./results/compose:/results"]

  agent-1:
    <<: *agent
    command: ["karma-agent", "--id", "1", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-2:
    <<: *agent
    command: ["karma-agent", "--id", "2", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-3:
    <<: *agent
    command: ["karma-agent", "--id", "3", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-4:
    <<: *agent
    command: ["karma-agent", "--id", "4", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-5:
    <<: *agent
    command: ["karma-agent", "--id", "5", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-6:
    <<: *agent
    command: ["karma-agent", "--id", "6", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-7:
    <<: *agent
    command: ["karma-agent", "--id", "7", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-8:
    <<: *agent
    command: ["karma-agent", "--id", "8", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-9:
    <<: *agent
    command: ["karma-agent", "--id", "9", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  agent-10:
    <<: *agent
    command: ["karma-agent", "--id", "10", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447"]

  # The viewer: subscribes to the world's keys and writes a Rerun recording (or serves it live:
  # replace --record by --serve). It alone uses the "viewer" build target with the Rerun extra.
  # Start it with: docker compose --profile viz up
  viewer:
    build: {context: ., target: viewer}
    image: karma-dmapf-viewer:latest
    profiles: ["viz"]
    depends_on: [hub]
    command: ["karma-viz", "--world", "demo", "--mode", "client", "--connect", "tcp/hub:7447",
              "--record", "/results/live.rrd"]
    volumes: ["./results/compose:/results"]
