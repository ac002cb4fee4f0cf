"""`mrcf up`: run the deployment that compose.yaml describes, as local processes.

No container engine runs on a developer's machine, so the launcher reads compose.yaml and
starts every service's own command with its own environment. `plan()` is pure (it only
reads files) and is what tests/test_launcher.py checks against compose.yaml; `Launcher`
runs a plan.

Modules: compose (reading compose.yaml into a plan), plans (the plan as data), options
(what a user chooses, and the remapping), probes (health), processes (a service's process,
its group and restart policy), state (launcher.json and the token file), rest (the REST
helpers shared with the CLI), joiners (`mrcf robot add`: a robot agent added to the running
deployment), up (the Launcher and `up()`).

Remapping rules, the only differences between a compose service and its local process:

1. argv is the compose `command` (a string is split the way compose splits it, shlex); an
   argv[0] of `python` becomes this interpreter (sys.executable).
2. The environment is os.environ overlaid with the service's compose `environment`, after
   interpolation (`$$`, `$VAR`, `${VAR}`, `${VAR:-default}`, `${VAR-default}`,
   `${VAR:+alt}`, `${VAR+alt}`, `${VAR:?error}`, `${VAR?error}`; variables come from
   os.environ, then from a `.env` file beside compose.yaml). Then, per variable:
   a. MRCF_BIND becomes 127.0.0.1; MRCF_DATA_DIR the service's own directory under the
      local data directory (absolute, DATA_DIR/services/<service>, DATA_DIR by default
      ./data; made before the service starts, as a container's volume is): no two
      services share one, as in containers; MRCF_API_TOKEN the launcher's token;
      MRCF_TICK_S --tick if given.
   b. A `*_PORT` variable whose value is a container port takes its local port.
   c. Any other value: an address `host:port` (bare, in a URL, or in a Zenoh endpoint such
      as `tls/router:PORT`) whose host is a compose service, 0.0.0.0, [::], localhost or
      127.0.0.1 becomes `127.0.0.1:<local port>` (so the commander's MRCF_FAULTS_URL,
      `http://faults:PORT` in compose.yaml, is the fault injector's local URL). In a list
      of endpoints (MRCF_ZENOH_ENDPOINT, MRCF_ZENOH_CONNECT: comma-separated) each is
      remapped, and those that become the same are listed once.
   Local ports: the well-known container ports of services/protocol/ports.py, ZENOH_PORT
   -> --zenoh-port, API_PORT -> --api-port, FAULTS_PORT -> --faults-port (by default the
   same numbers); any other port stays as it is (there is no NAT: a service listens on its
   port directly).
3. Health is the service's `x-mrcf-probe`, a compose extension field beside its
   healthcheck: `{tcp: "HOST:PORT"}` is a TCP connect, `{http: "URL"}` an HTTP GET that
   must answer 2xx, and `{process: true}` (or no probe and no healthcheck) means "the
   process has been running for 1 s" (so a process that crashes at start is not healthy);
   addresses are remapped as in 2c. A healthcheck without an x-mrcf-probe is a plan error;
   the launcher never reads the healthcheck itself, and tests/test_launcher.py checks that
   each probe names the address its healthcheck tests, so the two cannot drift apart.
4. `ports` are not published (each service listens on its local port itself), `volumes`
   are not mounted (each service has its own data directory, rule 2a), and image, build and
   other container settings do not apply. A bind mount from under `./data` (such as
   `./data/credentials/r1:/run/mrcf/credentials:ro`) is a path map instead: an argv
   element or environment value that is its container path, or below it, becomes the same
   path under the local data directory (DATA_DIR/credentials/r1/...). So the one-shot
   `credentials` service writes DATA_DIR/credentials at the first start, and each service's
   MRCF_ZENOH_CREDENTIALS names its own file there, the router's MRCF_ZENOH_AUTH_DIR its
   directory (docs/design.md § *Who may talk on the fabric*).

Profiles: a service with compose `profiles` (the joiner `r10`, profile `join`) is planned
only when one of its profiles is in Options.profiles, as `docker compose --profile NAME`
does; by default `mrcf up` leaves it out, and `mrcf robot add r10` starts it as compose
says (services/devtools/launcher/joiners.py).

Lifecycle:
- Services start in depends_on order (compose file order among equals). A service starts
  once each dependency meets its condition: service_started (it was started),
  service_healthy (its health probe passes, polled against a deadline),
  service_completed_successfully (it exited 0).
- Each service runs in a session (and process group) of its own, stdin from /dev/null,
  stdout and stderr appended to DATA_DIR/logs/<service>.log. When a service's main
  process exits, whatever is left of its group is killed (a container ends with its PID 1).
- Restart policies: "no" never restarts (a killed robot stays dead); "always" and
  "unless-stopped" restart after any exit; "on-failure[:N]" after a non-zero exit, at most
  N times. The delay starts at 0.1 s and doubles up to 60 s, and resets once a process has
  run for 10 s (Docker's rule).
- The API token is --token, else MRCF_API_TOKEN, else a fresh secrets.token_urlsafe(); the
  one in force is written to DATA_DIR/api-token (mode 0600) for the CLI. `--token ''`
  runs without authentication (and removes the file).
- With a mission, once the commander is healthy and the mission team's robots are alive
  with their specs announced (GET /api/v1/robots: `alive` true, `speed` not null; polled
  against a deadline; on timeout the missing ones are named and the mission is uploaded
  anyway), the mission is uploaded (POST /api/v1/missions).
- On SIGTERM or SIGINT every process group gets SIGTERM (reverse start order), then
  SIGKILL after the grace period (at once on a second signal); the launcher exits 0 once
  all are gone. On Linux a child also gets SIGTERM if the launcher itself dies
  (PR_SET_PDEATHSIG), so not even `kill -9` of the launcher leaves orphans behind.
- `mrcf robot add ID ...` (another terminal) drops a request in DATA_DIR/launcher/requests/;
  the loop polls for requests every 0.2 s, makes the robot's credentials, restarts the
  router when it did not know the principal at its start, and starts the agent as one of
  its services (restart "no", log DATA_DIR/logs/ID.log, stopped with the others); the
  answer is DATA_DIR/launcher/results/ID.json (services/devtools/launcher/joiners.py).
- DATA_DIR/launcher.json holds the running state (launcher pid, URLs, token file, and per
  service its pid, state, restarts, last exit code, command and log), rewritten atomically
  on every change; `mrcf status` and the tests read it. A second `mrcf up` on the same data
  directory refuses to start while the first is running.
"""

from __future__ import annotations

from services.devtools.launcher.compose import PROBE_FIELD, interpolate, load_compose, plan
from services.devtools.launcher.options import LOCALHOST, Options
from services.devtools.launcher.plans import ComposeError, Dependency, RestartPolicy, ServicePlan
from services.devtools.launcher.probes import HttpProbe, Probe, ProcessProbe, TcpProbe
from services.devtools.launcher.rest import alive_robots, auth_headers, http_error_lines
from services.devtools.launcher.state import (
    STATE_FILE,
    TOKEN_FILE,
    launcher_running,
    read_state,
    resolve_token,
    write_token,
)
from services.devtools.launcher.up import Launcher, UpConfig, up
from services.protocol.ports import API_PORT, FAULTS_PORT, ZENOH_PORT

__all__ = [
    "API_PORT",
    "FAULTS_PORT",
    "LOCALHOST",
    "PROBE_FIELD",
    "STATE_FILE",
    "TOKEN_FILE",
    "ZENOH_PORT",
    "ComposeError",
    "Dependency",
    "HttpProbe",
    "Launcher",
    "Options",
    "Probe",
    "ProcessProbe",
    "RestartPolicy",
    "ServicePlan",
    "TcpProbe",
    "UpConfig",
    "alive_robots",
    "auth_headers",
    "http_error_lines",
    "interpolate",
    "launcher_running",
    "load_compose",
    "plan",
    "read_state",
    "resolve_token",
    "up",
    "write_token",
]
