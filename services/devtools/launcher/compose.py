"""Reading compose.yaml into a launch plan: interpolation, `.env`, each service's command,
environment, dependencies, restart policy, probe and ports, and the start order.

`plan()` is pure (it only reads files); the rules it follows are those of
services/devtools/launcher/__init__.py.
"""

from __future__ import annotations

import os
import re
import shlex
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from services.devtools.launcher.options import (
    LOCAL_HOSTS,
    LOCALHOST,
    Options,
    remap_addresses,
    remap_env,
)
from services.devtools.launcher.plans import (
    CONDITIONS,
    ComposeError,
    Dependency,
    RestartMode,
    RestartPolicy,
    ServicePlan,
)
from services.devtools.launcher.probes import HttpProbe, Probe, ProcessProbe, TcpProbe

# The compose extension field (beside a service's healthcheck) that names its probe.
PROBE_FIELD = "x-mrcf-probe"

_VARIABLE = re.compile(
    r"\$(?:(?P<escaped>\$)"
    r"|\{(?P<braced>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-+?])(?P<arg>[^}]*))?\}"
    r"|(?P<named>[A-Za-z_][A-Za-z0-9_]*))"
)


def interpolate(text: str, variables: Mapping[str, str]) -> str:
    """Compose's variable interpolation of one string (no nesting inside defaults)."""

    def one(m: re.Match[str]) -> str:
        if m["escaped"]:
            return "$"
        if m["named"]:
            return variables.get(m["named"], "")
        name, op, arg = m["braced"], m["op"], m["arg"] or ""
        value = variables.get(name)
        is_set = value is not None
        non_empty = bool(value)
        if op is None:
            return value or ""
        if op == ":-":
            return value if non_empty and value is not None else arg
        if op == "-":
            return value if value is not None else arg
        if op == ":+":
            return arg if non_empty else ""
        if op == "+":
            return arg if is_set else ""
        if (op == ":?" and not non_empty) or (op == "?" and not is_set):
            raise ComposeError(f"variable {name} is required: {arg or 'not set'}")
        return value or ""

    return _VARIABLE.sub(one, text)


def _interpolate_tree(node: Any, variables: Mapping[str, str]) -> Any:
    if isinstance(node, str):
        return interpolate(node, variables)
    if isinstance(node, list):
        return [_interpolate_tree(x, variables) for x in node]
    if isinstance(node, dict):
        return {k: _interpolate_tree(v, variables) for k, v in node.items()}
    return node


def read_dotenv(path: Path) -> dict[str, str]:
    """KEY=VALUE lines of a compose `.env` file (comments, `export`, quotes); {} if absent."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise ComposeError(f"{path}: {exc.strerror}") from None
    out: dict[str, str] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        line = line.removeprefix("export ").strip()
        key, sep, value = line.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise ComposeError(f"{path}:{n}: expected KEY=VALUE, got {raw!r}")
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
            value = value[1:-1]
        out[key] = value
    return out


def load_compose(path: str | os.PathLike[str], environ: Mapping[str, str]) -> dict[str, Any]:
    """compose.yaml as data, YAML anchors and merges resolved and variables interpolated."""
    source = Path(path)
    try:
        doc = yaml.safe_load(source.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ComposeError(f"compose file not found: {source}") from None
    except OSError as exc:
        raise ComposeError(f"{source}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ComposeError(f"{source}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ComposeError(f"{source}: expected a mapping at the top level")
    variables = {**read_dotenv(source.parent / ".env"), **environ}
    result: dict[str, Any] = _interpolate_tree(doc, variables)
    return result


def _scalar(name: str, key: str, value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | int | float):
        return str(value)
    raise ComposeError(f"service {name}: environment {key} must be a scalar, got {value!r}")


def _environment(name: str, raw: object, variables: Mapping[str, str]) -> dict[str, str]:
    """A compose `environment` (mapping or KEY=VALUE list); a bare KEY passes the host's."""
    out: dict[str, str] = {}
    items: Iterable[tuple[str, object]]
    if raw is None:
        return out
    if isinstance(raw, dict):
        items = ((str(k), v) for k, v in raw.items())
    elif isinstance(raw, list):
        pairs: list[tuple[str, object]] = []
        for entry in raw:
            k, sep, v = str(entry).partition("=")
            pairs.append((k, v if sep else None))
        items = pairs
    else:
        raise ComposeError(f"service {name}: environment must be a mapping or a list")
    for key, value in items:
        if value is None:
            if key in variables:
                out[key] = variables[key]
        else:
            out[key] = _scalar(name, key, value)
    return out


def _argv(name: str, raw: object, python: str) -> tuple[str, ...]:
    if isinstance(raw, str):
        argv = shlex.split(raw)
    elif isinstance(raw, list) and all(isinstance(x, str | int | float) for x in raw):
        argv = [str(x) for x in raw]
    elif raw is None:
        raise ComposeError(
            f"service {name}: no command (the launcher cannot read an image's default)"
        )
    else:
        raise ComposeError(f"service {name}: command must be a string or a list of strings")
    if not argv:
        raise ComposeError(f"service {name}: empty command")
    if argv[0] == "python":
        argv[0] = python
    return tuple(argv)


def _restart(name: str, raw: object) -> RestartPolicy:
    text = "no" if raw is None or raw is False else str(raw)
    mode, _, retries = text.partition(":")
    simple: dict[str, RestartMode] = {"no": "no", "always": "always"}
    simple["unless-stopped"] = "unless-stopped"
    if mode in simple and not retries:
        return RestartPolicy(simple[mode])
    if mode == "on-failure" and (not retries or retries.isdigit()):
        return RestartPolicy("on-failure", int(retries) if retries else None)
    raise ComposeError(f"service {name}: unknown restart policy {text!r}")


def _depends_on(name: str, raw: object, services: Sequence[str]) -> tuple[Dependency, ...]:
    deps: list[Dependency] = []
    if raw is None:
        return ()
    if isinstance(raw, list):
        deps = [Dependency(str(d)) for d in raw]
    elif isinstance(raw, dict):
        for dep, spec in raw.items():
            condition = spec.get("condition") if isinstance(spec, dict) else None
            condition = condition or "service_started"
            known = [c for c in CONDITIONS if c == condition]
            if not known:
                raise ComposeError(f"service {name}: unknown depends_on condition {condition!r}")
            deps.append(Dependency(str(dep), known[0]))
    else:
        raise ComposeError(f"service {name}: depends_on must be a list or a mapping")
    for d in deps:
        if d.service not in services:
            raise ComposeError(f"service {name} depends on unknown service {d.service!r}")
    return tuple(deps)


def _healthcheck_enabled(name: str, raw: object) -> bool:
    if raw is None:
        return False
    if not isinstance(raw, dict):
        raise ComposeError(f"service {name}: healthcheck must be a mapping")
    test = raw.get("test")
    return not (raw.get("disable") or test is None or test == ["NONE"])


def _probe(
    name: str, svc: Mapping[str, Any], hosts: frozenset[str], ports: Mapping[int, int]
) -> Probe:
    """The service's `x-mrcf-probe`, its addresses remapped; without one, the process probe
    (a healthcheck without one is an error: the launcher does not read healthchecks)."""
    forms = "{tcp: HOST:PORT}, {http: URL} or {process: true}"
    raw = svc.get(PROBE_FIELD)
    if raw is None:
        if _healthcheck_enabled(name, svc.get("healthcheck")):
            raise ComposeError(
                f"service {name}: a healthcheck needs an {PROBE_FIELD} beside it, what the "
                f"launcher probes instead: {forms}"
            )
        return ProcessProbe()
    if isinstance(raw, dict) and len(raw) == 1:
        ((kind, target),) = raw.items()
        if kind == "tcp" and isinstance(target, str):
            host, sep, port = target.rpartition(":")
            if sep and host and port.isdigit():
                if host in hosts:
                    return TcpProbe(LOCALHOST, ports.get(int(port), int(port)))
                return TcpProbe(host, int(port))
        if kind == "http" and isinstance(target, str) and re.match(r"https?://", target):
            return HttpProbe(remap_addresses(target, hosts, ports))
        if kind == "process" and target is True:
            return ProcessProbe()
    raise ComposeError(f"service {name}: {PROBE_FIELD} must be {forms}, got {raw!r}")


def _ports(name: str, raw: object, ports: Mapping[int, int]) -> tuple[tuple[int, int], ...]:
    out: list[tuple[int, int]] = []
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise ComposeError(f"service {name}: ports must be a list")
    for entry in raw:
        if isinstance(entry, dict):
            target = entry.get("target")
        else:
            target = str(entry).split("/")[0].rsplit(":", 1)[-1]
        try:
            container = int(str(target))
        except ValueError:
            raise ComposeError(f"service {name}: cannot read port {entry!r}") from None
        out.append((ports.get(container, container), container))
    return tuple(out)


# The host directory of compose.yaml's bind mounts that `mrcf up` maps onto its data
# directory (rule 4 of services/devtools/launcher/__init__.py).
DATA_SOURCE = "./data"


def _data_mounts(name: str, raw: object, data: Path) -> dict[str, Path]:
    """Container path -> local path of each bind mount from under ./data (rule 4)."""
    out: dict[str, Path] = {}
    if raw is None:
        return out
    if not isinstance(raw, list):
        raise ComposeError(f"service {name}: volumes must be a list")
    for entry in raw:
        if isinstance(entry, dict):
            source, target = str(entry.get("source", "")), str(entry.get("target", ""))
        else:
            source, _, rest = str(entry).partition(":")
            target = rest.split(":")[0]
        source = source.rstrip("/")
        if source != DATA_SOURCE and not source.startswith(DATA_SOURCE + "/"):
            continue
        if not target.startswith("/"):
            raise ComposeError(f"service {name}: cannot read volume {entry!r}")
        out[target.rstrip("/")] = data / source[len(DATA_SOURCE) :].lstrip("/")
    return out


def remap_mounted(value: str, mounts: Mapping[str, Path]) -> str:
    """A container path under one of `mounts` as its local path; anything else as it is."""
    for target, local in mounts.items():
        if value == target:
            return str(local)
        if value.startswith(target + "/"):
            return str(local / value[len(target) + 1 :])
    return value


def start_order(services: Mapping[str, ServicePlan]) -> list[str]:
    """Dependencies first; compose file order among services that are ready together."""
    order: list[str] = []
    placed: set[str] = set()
    pending = list(services)
    while pending:
        for name in pending:
            if all(d.service in placed for d in services[name].depends_on):
                order.append(name)
                placed.add(name)
                pending.remove(name)
                break
        else:
            raise ComposeError(f"depends_on has a cycle among {', '.join(pending)}")
    return order


def _profiles(name: str, svc: Mapping[str, Any]) -> tuple[str, ...]:
    raw = svc.get("profiles")
    if raw is None:
        return ()
    if not isinstance(raw, list) or not all(isinstance(x, str) and x for x in raw):
        raise ComposeError(f"service {name}: profiles must be a list of names")
    return tuple(raw)


def plan(compose_path: str | os.PathLike[str], options: Options) -> list[ServicePlan]:
    """The launch plan of compose.yaml, in start order: every service without `profiles`
    and those of a profile in `options.profiles` (compose's rule for `--profile`). Pure:
    starts nothing, writes nothing."""
    active, _ = plan_with_profiled(compose_path, options)
    return active


def profiled(compose_path: str | os.PathLike[str], options: Options) -> dict[str, ServicePlan]:
    """The plans of the services that `plan()` leaves out (their profiles are not active),
    by name: what `mrcf robot add` starts as is (compose.yaml's joiner `r10`)."""
    _, inactive = plan_with_profiled(compose_path, options)
    return inactive


def plan_with_profiled(
    compose_path: str | os.PathLike[str], options: Options
) -> tuple[list[ServicePlan], dict[str, ServicePlan]]:
    """`plan()` and `profiled()` in one reading of compose.yaml."""
    path = Path(compose_path)
    variables = {**read_dotenv(path.parent / ".env"), **options.environ}
    doc = load_compose(path, options.environ)
    services = doc.get("services")
    if not isinstance(services, dict) or not services:
        raise ComposeError(f"{path}: no services")
    names = [str(n) for n in services]
    hosts = LOCAL_HOSTS | set(names)
    ports = options.port_map()
    data = options.data_path()
    cwd = Path(os.path.abspath(path.parent))
    plans: dict[str, ServicePlan] = {}
    inactive: set[str] = set()
    for name, svc in services.items():
        name = str(name)
        if not isinstance(svc, dict):
            raise ComposeError(f"service {name}: expected a mapping")
        profiles = _profiles(name, svc)
        if profiles and not set(profiles) & set(options.profiles):
            inactive.add(name)
        for unsupported in ("entrypoint", "env_file"):
            if unsupported in svc:
                raise ComposeError(f"service {name}: the launcher does not support {unsupported}")
        compose_env = _environment(name, svc.get("environment"), variables)
        mounts = _data_mounts(name, svc.get("volumes"), data)
        environment = {
            k: remap_mounted(remap_env(k, v, hosts, ports, options, name), mounts)
            for k, v in compose_env.items()
        }
        argv = _argv(name, svc.get("command"), options.python)
        plans[name] = ServicePlan(
            name=name,
            argv=tuple(remap_mounted(a, mounts) for a in argv),
            environment=environment,
            env={**options.environ, **environment},
            depends_on=_depends_on(name, svc.get("depends_on"), names),
            restart=_restart(name, svc.get("restart")),
            probe=_probe(name, svc, hosts, ports),
            ports=_ports(name, svc.get("ports"), ports),
            cwd=cwd,
            log=data / "logs" / f"{name}.log",
        )
    active = {n: p for n, p in plans.items() if n not in inactive}
    for p in active.values():
        for d in p.depends_on:
            if d.service in inactive:
                raise ComposeError(
                    f"service {p.name} depends on {d.service}, whose profiles are not active"
                )
    order = start_order(active)
    return [active[n] for n in order], {n: plans[n] for n in plans if n in inactive}
