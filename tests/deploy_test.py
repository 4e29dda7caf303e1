#!/usr/bin/env python3
"""Keeps the deployment files in deploy/ consistent with the code.

  tests/deploy_test.py --source REPO --bin BUILD_DIR/bin [unittest arguments]

Static checks: every YAML file parses; the Kubernetes objects have the structure the
deployment relies on (probes on the health port, Services whose targetPorts exist, the job
store on the StatefulSet's volume, workers that dial a Service and listen on nothing but the
health port, files under mounted Secrets); every --flag the Dockerfile, docker-compose.yml, the Kubernetes args, the systemd
units and deploy/README.md pass exists in that binary's --help; the binaries named are exactly
the ones the build produces; ports agree everywhere; the image's runtime packages are exactly
the Debian packages that own the libraries `ldd` lists. With kubectl: `kubectl kustomize`
renders deploy/k8s (with and without the mTLS component). With systemd-analyze: `verify`
accepts the units. With openssl: the daemons start with each deployment's own arguments
(addresses moved to loopback ports, files to generated secrets), the worker registers with
the coordinator over TLS with the token, and both stop cleanly on SIGTERM.

Standard library plus PyYAML (Debian: python3-yaml) only.
"""

import argparse
import functools
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import unittest

import yaml

SOURCE = None  # repository root (--source)
BIN = None  # directory with the built binaries (--bin)

DAEMONS = ("rpgpe-coordinator", "rpgpe-worker")
CLI = "rpgpe"
# Flags whose value is a file path inside the container / host.
FILE_FLAGS = ("--auth-token-file", "--tls-cert", "--tls-key", "--tls-ca")
# Shared libraries that never come from the image's package list: the essential C runtime
# (in every Debian image) and the sanitizer runtimes of an ASan/UBSan build.
BASE_PACKAGES = {"libc6", "libgcc-s1"}
SANITIZER_PACKAGE = re.compile(r"^lib(asan|ubsan|lsan|tsan|hwasan)\d+$")


def path(*parts):
    return os.path.join(SOURCE, *parts)


def read(*parts):
    with open(path(*parts), encoding="utf-8") as f:
        return f.read()


def rel(p):
    return os.path.relpath(p, SOURCE)


# --------------------------------------------------------------------------------------------
# Invocations: a binary and its arguments, as written in one deployment file.


class Invocation:
    def __init__(self, where, binary, args):
        self.where = where  # e.g. "deploy/docker-compose.yml: services.worker.command"
        self.binary = binary  # basename: rpgpe, rpgpe-coordinator, rpgpe-worker
        self.args = list(args)

    def flags(self):
        return [a.split("=", 1)[0] for a in self.args if re.match(r"^--[A-Za-z0-9]", a)]

    def value(self, flag):
        """The value of the last `flag VALUE` or `flag=VALUE`; None when absent."""
        found = None
        for i, a in enumerate(self.args):
            if a == flag and i + 1 < len(self.args):
                found = self.args[i + 1]
            elif a.startswith(flag + "="):
                found = a[len(flag) + 1:]
        return found

    def subcommand(self):
        for a in self.args:
            if not a.startswith("-"):
                return a
            break
        return None

    def __repr__(self):
        return f"{self.where}: {self.binary} {' '.join(self.args)}"


def port_of(address):
    """The port of HOST:PORT (also [V6]:PORT and $(VAR):PORT); None without one."""
    m = re.search(r":(\d+)$", address or "")
    return int(m.group(1)) if m else None


def host_of(address):
    return address.rsplit(":", 1)[0] if address and ":" in address else address


SEPARATORS = {";", "&&", "||", "|", "&", "(", ")", "{", "}", "\n"}
PREFIX_WORDS = {"exec", "env", "sudo", "nohup", "time", "command"}


def shell_words(text):
    lexer = shlex.shlex(text, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    lexer.commenters = "#"
    return list(lexer)


def invocations_in_shell(where, text, binaries):
    """Invocations of `binaries` in a shell command line: at command position (after an
    optional exec/env/VAR=value prefix), in `docker ... exec SERVICE CMD` / `docker run IMAGE
    CMD`, or after `--` in `kubectl ... exec POD -- CMD`."""
    found = []
    words = shell_words(text)
    commands, current = [], []
    for w in words:
        if w in SEPARATORS or re.fullmatch(r"[();<>|&]+", w):  # shlex joins e.g. ");"
            if current:
                commands.append(current)
            current = []
        else:
            current.append(w)
    if current:
        commands.append(current)
    for cmd in commands:
        i = 0
        while i < len(cmd) and (cmd[i] in PREFIX_WORDS or re.match(r"^[A-Za-z_]\w*=", cmd[i])):
            i += 1
        if i >= len(cmd):
            continue
        start = None
        head = os.path.basename(cmd[i])
        if head in binaries:
            start = i
        elif head in ("kubectl", "docker", "podman") and "--" in cmd[i:]:
            j = cmd.index("--", i) + 1
            if j < len(cmd) and os.path.basename(cmd[j]) in binaries:
                start = j
        elif head in ("docker", "podman"):
            for j in range(i + 1, len(cmd)):
                if cmd[j] in ("exec", "run"):
                    # options, then the service / image, then the command
                    k = j + 1
                    while k < len(cmd) and cmd[k].startswith("-"):
                        k += 1
                    k += 1
                    if k < len(cmd) and os.path.basename(cmd[k]) in binaries:
                        start = k
                    break
        if start is not None:
            found.append(Invocation(where, os.path.basename(cmd[start]), cmd[start + 1:]))
    return found


def invocations_in_argv(where, argv, binaries):
    """An exec-form command (Dockerfile JSON form, compose list, Kubernetes command+args)."""
    if not argv:
        return []
    head = os.path.basename(str(argv[0]))
    if head in binaries:
        return [Invocation(where, head, [str(a) for a in argv[1:]])]
    if head in ("sh", "bash", "/bin/sh") and len(argv) >= 3 and argv[1] == "-c":
        return invocations_in_shell(where, str(argv[2]), binaries)
    return []


# --------------------------------------------------------------------------------------------
# The build: which binaries it produces, and what they accept.


# The product's source folders (README "Layout"); tests/ and bench/ build tools, not services.
PRODUCT_DIRS = ("common", "proto", "server", "worker", "client")


@functools.lru_cache(maxsize=None)
def produced_binaries():
    """Targets of the product folders whose RUNTIME_OUTPUT_DIRECTORY is
    ${PROJECT_BINARY_DIR}/bin: what the image and the units ship."""
    names = set()
    pattern = re.compile(
        r"set_target_properties\(\s*([\w-]+)\s+PROPERTIES[^)]*RUNTIME_OUTPUT_DIRECTORY\s+"
        r"\$\{PROJECT_BINARY_DIR\}/bin\b", re.S)
    for root, dirs, files in (w for d in PRODUCT_DIRS for w in os.walk(path(d))):
        if "CMakeLists.txt" in files:
            with open(os.path.join(root, "CMakeLists.txt"), encoding="utf-8") as f:
                names.update(pattern.findall(f.read()))
    return frozenset(names)


def clean_env():
    env = {k: v for k, v in os.environ.items() if not k.startswith("RPGPE_")}
    return env


@functools.lru_cache(maxsize=None)
def help_flags(binary, subcommand=None):
    argv = [os.path.join(BIN, binary)] + ([subcommand] if subcommand else []) + ["--help"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=30, env=clean_env())
    if r.returncode != 0:
        raise AssertionError(f"{' '.join(argv)} exited {r.returncode}: {r.stderr.strip()}")
    return frozenset(re.findall(r"(?<![\w-])(--[A-Za-z0-9][\w-]*)", r.stdout + r.stderr))


def missing_flags(invocations):
    """['where: binary [sub]: --flag', ...] for flags the binary's --help does not list."""
    problems = []
    for inv in invocations:
        sub = inv.subcommand() if inv.binary == CLI else None
        known = help_flags(inv.binary, sub)
        for flag in inv.flags():
            if flag not in known:
                name = inv.binary + (f" {sub}" if sub else "")
                problems.append(f"{inv.where}: {name}: {flag}")
    return problems


# --------------------------------------------------------------------------------------------
# Dockerfile


class Dockerfile:
    def __init__(self, text):
        self.stages = []  # [{"from": "...", "name": ..., "instructions": [(INSTR, rest)]}]
        buf = ""
        for raw in text.splitlines():
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            if line.endswith("\\"):
                buf += line[:-1] + " "
                continue
            line = buf + line
            buf = ""
            instr, _, rest = line.partition(" ")
            instr, rest = instr.upper(), rest.strip()
            if instr == "FROM":
                parts = rest.split()
                name = parts[2] if len(parts) >= 3 and parts[1].upper() == "AS" else None
                self.stages.append({"from": parts[0], "name": name, "instructions": []})
            self.stages[-1]["instructions"].append((instr, rest))

    @property
    def final(self):
        return self.stages[-1]

    def all(self, instr, stage=None):
        stages = [stage] if stage else self.stages
        return [rest for s in stages for (i, rest) in s["instructions"] if i == instr]

    def exec_form(self, instr):
        values = self.all(instr, self.final)
        if not values:
            return []
        rest = values[-1]
        return json.loads(rest) if rest.startswith("[") else ["/bin/sh", "-c", rest]

    def invocations(self):
        argv = self.exec_form("ENTRYPOINT") + self.exec_form("CMD")
        return invocations_in_argv("deploy/Dockerfile: ENTRYPOINT/CMD", argv,
                                   produced_binaries())

    def copies_from(self, stage_name):
        """[(sources, destination)] of COPY --from=stage_name in the final stage."""
        out = []
        for rest in self.all("COPY", self.final):
            words = shlex.split(rest)
            opts = [w for w in words if w.startswith("--")]
            paths = [w for w in words if not w.startswith("--")]
            if f"--from={stage_name}" in opts:
                out.append((paths[:-1], paths[-1]))
        return out

    def exposed(self):
        ports = set()
        for rest in self.all("EXPOSE", self.final):
            ports.update(int(p.split("/")[0]) for p in rest.split())
        return ports

    def user(self):
        users = self.all("USER", self.final)
        return users[-1] if users else None

    def apt_packages(self, stage):
        packages = []
        for rest in self.all("RUN", stage):
            words = shell_words(rest)
            for i, w in enumerate(words):
                if w == "install" and i > 0 and words[i - 1] in ("apt-get", "apt"):
                    for p in words[i + 1:]:
                        if p in SEPARATORS:
                            break
                        if not p.startswith("-"):
                            packages.append(p)
        return packages


@functools.lru_cache(maxsize=None)
def dockerfile():
    return Dockerfile(read("deploy", "Dockerfile"))


# --------------------------------------------------------------------------------------------
# docker-compose.yml


COMPOSE_VAR = re.compile(
    r"\$\$|\$\{(?P<braced>[A-Za-z_]\w*)(?:(?P<op>:?[-?+])(?P<arg>[^}]*))?\}|\$(?P<named>[A-Za-z_]\w*)")


def compose_interpolate(value):
    """Compose's variable interpolation with every variable unset (defaults apply)."""
    if isinstance(value, dict):
        return {k: compose_interpolate(v) for k, v in value.items()}
    if isinstance(value, list):
        return [compose_interpolate(v) for v in value]
    if not isinstance(value, str):
        return value

    def repl(m):
        if m.group(0) == "$$":
            return "$"
        op = m.group("op") or ""
        return m.group("arg") if op in (":-", "-") else ""

    return COMPOSE_VAR.sub(repl, value)


@functools.lru_cache(maxsize=None)
def compose():
    with open(path("deploy", "docker-compose.yml"), encoding="utf-8") as f:
        return compose_interpolate(yaml.safe_load(f))


def compose_invocations():
    found = []
    for name, service in compose()["services"].items():
        argv = []
        for key in ("entrypoint", "command"):
            v = service.get(key)
            if isinstance(v, str):
                argv += shlex.split(v)
            elif v:
                argv += [str(a) for a in v]
        where = f"deploy/docker-compose.yml: services.{name}"
        for inv in invocations_in_argv(where, argv, produced_binaries()):
            inv.service = name
            found.append(inv)
    return found


# --------------------------------------------------------------------------------------------
# Kubernetes


K8S_DIR = ("deploy", "k8s")
WORKLOAD_KINDS = ("Deployment", "StatefulSet", "DaemonSet", "Job")


def yaml_files(*parts):
    out = []
    for root, dirs, files in os.walk(path(*parts)):
        dirs.sort()
        out += [os.path.join(root, f) for f in sorted(files) if f.endswith((".yaml", ".yml"))]
    return out


def load_all(file):
    with open(file, encoding="utf-8") as f:
        return [d for d in yaml.safe_load_all(f) if d is not None]


@functools.lru_cache(maxsize=None)
def kustomization(directory):
    for name in ("kustomization.yaml", "kustomization.yml", "Kustomization"):
        p = os.path.join(directory, name)
        if os.path.exists(p):
            return load_all(p)[0]
    raise AssertionError(f"no kustomization.yaml in {rel(directory)}")


def static_k8s_objects():
    """The objects of deploy/k8s/kustomization.yaml's resources, as written (no kustomize)."""
    base = path(*K8S_DIR)
    k = kustomization(base)
    objects = []
    for r in k.get("resources", []):
        p = os.path.join(base, r)
        if os.path.isdir(p):
            raise AssertionError(f"{r}: nested kustomizations are not followed by this test")
        for d in load_all(p):
            d.setdefault("metadata", {})
            if k.get("namespace") and d.get("kind") != "Namespace":
                d["metadata"].setdefault("namespace", k["namespace"])
            objects.append(d)
    return objects


def kubectl_kustomize(directory):
    r = subprocess.run(["kubectl", "kustomize", directory], capture_output=True, text=True,
                       timeout=60)
    if r.returncode != 0:
        raise AssertionError(f"kubectl kustomize {directory} failed:\n{r.stderr}")
    return [d for d in yaml.safe_load_all(r.stdout) if d is not None]


def workloads(objects):
    return [o for o in objects if o.get("kind") in WORKLOAD_KINDS]


def pod_spec(workload):
    return workload["spec"]["template"]["spec"]


def k8s_invocations(objects, label):
    found = []
    for w in workloads(objects):
        for c in pod_spec(w).get("containers", []) + pod_spec(w).get("initContainers", []):
            argv = [str(a) for a in (c.get("command") or []) + (c.get("args") or [])]
            where = f"{label}: {w['kind']}/{w['metadata']['name']} container {c.get('name')}"
            for inv in invocations_in_argv(where, argv, produced_binaries()):
                inv.workload, inv.container = w, c
                found.append(inv)
    return found


def json_patch_flag_invocations():
    """--flags that deploy/k8s JSON patches add to container args, as invocations of the
    binary the patched workload runs (so a patch is checked even without kubectl)."""
    base_invocations = k8s_invocations(static_k8s_objects(), "deploy/k8s")
    found = []
    for file in yaml_files(*K8S_DIR):
        directory = os.path.dirname(file)
        try:
            k = kustomization(directory)
        except AssertionError:
            continue
        for patch in k.get("patches", []) + k.get("patchesJson6902", []):
            if "path" not in patch or os.path.join(directory, patch["path"]) != file:
                continue
            ops = load_all(file)[0]
            if not isinstance(ops, list):
                continue
            kind = re.compile(patch.get("target", {}).get("kind", ".*"))
            values = [str(op.get("value")) for op in ops
                      if op.get("op") in ("add", "replace") and "/args" in op.get("path", "")]
            for inv in base_invocations:
                if kind.fullmatch(inv.workload["kind"]):
                    found.append(Invocation(f"{rel(file)} on {inv.workload['kind']}/"
                                            f"{inv.workload['metadata']['name']}",
                                            inv.binary, values))
    return found


def check_k8s_objects(test, objects, label):
    """The structure deploy/k8s relies on; `objects` as written or as kustomize renders them."""
    by_kind = {}
    for o in objects:
        test.assertIn("apiVersion", o, f"{label}: object without apiVersion: {o}")
        test.assertIn("kind", o, f"{label}: object without kind: {o}")
        test.assertTrue(o.get("metadata", {}).get("name"), f"{label}: {o['kind']} without name")
        by_kind.setdefault(o["kind"], {})[o["metadata"]["name"]] = o
        if o["kind"] != "Namespace":
            test.assertEqual(o["metadata"].get("namespace"), "rpgpe",
                             f"{label}: {o['kind']}/{o['metadata']['name']} namespace")
    test.assertIn("rpgpe", by_kind.get("Namespace", {}), f"{label}: Namespace rpgpe")
    secrets = by_kind.get("Secret", {})
    secret_keys = {n: set((s.get("data") or {}).keys()) | set((s.get("stringData") or {}).keys())
                   for n, s in secrets.items()}
    test.assertIn("token", secret_keys.get("rpgpe-auth", set()), f"{label}: Secret rpgpe-auth")
    test.assertLessEqual({"tls.crt", "tls.key", "ca.crt"}, secret_keys.get("rpgpe-tls", set()),
                         f"{label}: Secret rpgpe-tls keys")

    expected_uid = int(dockerfile().user().split(":")[0])
    invocations = {inv.binary: inv for inv in k8s_invocations(objects, label)}
    test.assertEqual(set(invocations), set(DAEMONS), f"{label}: the containers' binaries")

    services = by_kind.get("Service", {})
    for w in workloads(objects):
        name = f"{label}: {w['kind']}/{w['metadata']['name']}"
        spec = pod_spec(w)
        labels = w["spec"]["template"]["metadata"].get("labels", {})
        selector = w["spec"]["selector"]["matchLabels"]
        test.assertLessEqual(selector.items(), labels.items(), f"{name}: selector vs labels")
        pod_sc = spec.get("securityContext", {})
        test.assertIs(pod_sc.get("runAsNonRoot"), True, f"{name}: runAsNonRoot")
        test.assertEqual(pod_sc.get("runAsUser"), expected_uid, f"{name}: runAsUser = image USER")
        volumes = {v["name"]: v for v in spec.get("volumes", [])}
        claims = {t["metadata"]["name"] for t in w["spec"].get("volumeClaimTemplates", [])}
        for c in spec["containers"]:
            cname = f"{name} container {c['name']}"
            test.assertTrue(c.get("image"), f"{cname}: image")
            test.assertTrue(c.get("command"), f"{cname}: command (the image has no ENTRYPOINT)")
            test.assertTrue(c.get("args"), f"{cname}: args")
            sc = c.get("securityContext", {})
            test.assertIs(sc.get("allowPrivilegeEscalation"), False, f"{cname}: privilege esc.")
            test.assertIs(sc.get("readOnlyRootFilesystem"), True, f"{cname}: read-only root")
            test.assertIn("ALL", sc.get("capabilities", {}).get("drop", []), f"{cname}: caps")
            requests = c.get("resources", {}).get("requests", {})
            test.assertTrue({"cpu", "memory"} <= set(requests), f"{cname}: resource requests")
            test.assertIn("memory", c.get("resources", {}).get("limits", {}), f"{cname}: limit")
            inv = next(i for i in k8s_invocations([w], label) if i.container is c)
            container_ports = {p["containerPort"]: p.get("name") for p in c.get("ports", [])}
            listen, health = inv.value("--listen"), inv.value("--health-listen")
            if inv.binary == "rpgpe-coordinator":
                test.assertIn(port_of(listen), container_ports, f"{cname}: --listen {listen} port")
            test.assertIn(port_of(health), container_ports, f"{cname}: --health-listen port")
            for probe in ("livenessProbe", "readinessProbe", "startupProbe"):
                if probe == "startupProbe" and probe not in c:
                    continue
                test.assertIn(probe, c, f"{cname}: {probe}")
                test.assertIn("grpc", c[probe], f"{cname}: {probe} is a native gRPC probe")
                test.assertEqual(c[probe]["grpc"]["port"], port_of(health),
                                 f"{cname}: {probe} port is the --health-listen port")
            # $(VAR) references are defined.
            env = {e["name"]: e for e in c.get("env", [])}
            for a in c.get("args", []):
                for var in re.findall(r"\$\(([A-Za-z_]\w*)\)", str(a)):
                    test.assertIn(var, env, f"{cname}: $({var}) in args has no env entry")
            mounts = {m["mountPath"].rstrip("/"): m for m in c.get("volumeMounts", [])}
            for m in mounts.values():
                test.assertTrue(m["name"] in volumes or m["name"] in claims,
                                f"{cname}: volumeMount {m['name']} has no volume")

            def mount_of(file):
                d = os.path.dirname(file)
                test.assertIn(d, mounts, f"{cname}: {file} is not in a mounted directory")
                return mounts[d]

            for flag in FILE_FLAGS:
                file = inv.value(flag)
                if file is None:
                    continue
                m = mount_of(file)
                v = volumes.get(m["name"], {})
                test.assertIn("secret", v, f"{cname}: {flag} {file} is not from a Secret")
                secret_name = v["secret"]["secretName"]
                keys = secret_keys.get(secret_name, set())
                items = {i["path"]: i["key"] for i in v["secret"].get("items", [])}
                key = items.get(os.path.basename(file), os.path.basename(file))
                test.assertIn(key, keys, f"{cname}: {flag} {file}: no key {key} in {secret_name}")
            if inv.binary == "rpgpe-coordinator":
                test.assertEqual(w["kind"], "StatefulSet", f"{cname}: coordinator workload")
                test.assertEqual(w["spec"].get("replicas"), 1, f"{cname}: one coordinator")
                db_dir = os.path.dirname(inv.value("--db"))
                test.assertIn(db_dir, mounts, f"{cname}: --db directory {db_dir} not mounted")
                test.assertIn(mounts[db_dir]["name"], claims,
                              f"{cname}: --db directory is not on the volumeClaimTemplate")
                headless = services.get(w["spec"].get("serviceName"))
                test.assertIsNotNone(headless, f"{cname}: serviceName has no Service")
                test.assertEqual(headless["spec"].get("clusterIP"), "None", "headless Service")
                test.assertIn("fsGroup", pod_sc, f"{cname}: fsGroup for the volume")
            if inv.binary == "rpgpe-worker":
                # Workers dial out: no rpgpe port, only the health port.
                test.assertIsNone(listen, f"{cname}: workers have no --listen")
                test.assertEqual(set(container_ports), {port_of(health)},
                                 f"{cname}: the health port is the worker's only port")
                # --coordinator names a Service whose port leads to the coordinator's --listen.
                target = inv.value("--coordinator")
                svc_name = host_of(target).split(".")[0]
                test.assertIn(svc_name, services, f"{cname}: --coordinator {target}: no Service")
                test.assertIn(host_of(target), {
                    svc_name, f"{svc_name}.rpgpe", f"{svc_name}.rpgpe.svc",
                    f"{svc_name}.rpgpe.svc.cluster.local"}, f"{cname}: --coordinator host")
                svc_ports = {p["port"]: p for p in services[svc_name]["spec"]["ports"]}
                test.assertIn(port_of(target), svc_ports, f"{cname}: --coordinator port")

    # Services: the selected pods exist and have the targetPorts.
    for sname, s in services.items():
        selected = [w for w in workloads(objects)
                    if s["spec"].get("selector") and s["spec"]["selector"].items()
                    <= w["spec"]["template"]["metadata"].get("labels", {}).items()]
        test.assertTrue(selected, f"{label}: Service {sname} selects no workload")
        for p in s["spec"]["ports"]:
            target = p.get("targetPort", p["port"])
            for w in selected:
                ports = [cp for c in pod_spec(w)["containers"] for cp in c.get("ports", [])]
                ok = any(cp.get("name") == target or cp["containerPort"] == target
                         for cp in ports)
                test.assertTrue(ok, f"{label}: Service {sname} targetPort {target} is not a "
                                    f"containerPort of {w['metadata']['name']}")
    coordinator_svc = services.get("rpgpe-coordinator")
    test.assertIsNotNone(coordinator_svc, f"{label}: Service rpgpe-coordinator")
    test.assertIn(coordinator_svc["spec"].get("type", "ClusterIP"), ("ClusterIP",))
    grpc_port = [p for p in coordinator_svc["spec"]["ports"] if p.get("name") == "grpc"]
    test.assertTrue(grpc_port, f"{label}: Service rpgpe-coordinator has a port named grpc")
    test.assertEqual(grpc_port[0]["port"],
                     port_of(invocations["rpgpe-coordinator"].value("--listen")),
                     f"{label}: Service rpgpe-coordinator port = coordinator --listen port")


# --------------------------------------------------------------------------------------------
# systemd


SYSTEMD_DIR = ("deploy", "systemd")


def parse_unit(text):
    sections, current, buf = {}, None, ""
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith(("#", ";")) or (not line and not buf):
            continue
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        line, buf = buf + line, ""
        if line.startswith("["):
            current = line.strip("[]")
            sections.setdefault(current, [])
            continue
        key, _, value = line.partition("=")
        sections[current].append((key.strip(), value.strip()))
    return sections


def unit_files():
    return sorted(f for f in os.listdir(path(*SYSTEMD_DIR)) if f.endswith(".service"))


def unit(name):
    return parse_unit(read(*SYSTEMD_DIR, name))


def unit_values(name, section, key):
    return [v for k, v in unit(name).get(section, []) if k == key]


def unit_environment(name):
    env = {}
    for v in unit_values(name, "Service", "Environment"):
        for assignment in shlex.split(v):
            k, _, val = assignment.partition("=")
            env[k] = val
    return env


def env_example():
    env = {}
    for raw in read(*SYSTEMD_DIR, "rpgpe.env.example").splitlines():
        m = re.match(r"^\s*([A-Za-z_]\w*)=(.*)$", raw)
        if m:
            env[m.group(1)] = m.group(2)
    return env


def exec_start_words(name):
    starts = unit_values(name, "Service", "ExecStart")
    assert len(starts) == 1, f"{name}: one ExecStart"
    return shlex.split(starts[0].lstrip("-@:+!"))


def systemd_invocations():
    found = []
    for name in unit_files():
        words = exec_start_words(name)
        where = f"deploy/systemd/{name}: ExecStart"
        inv = Invocation(where, os.path.basename(words[0]), words[1:])
        inv.path, inv.unit = words[0], name
        found.append(inv)
    # Extra flags in the environment file example, commented-out examples included.
    owners = {"RPGPE_COORDINATOR_ARGS": "rpgpe-coordinator", "RPGPE_WORKER_ARGS": "rpgpe-worker"}
    for raw in read(*SYSTEMD_DIR, "rpgpe.env.example").splitlines():
        m = re.match(r"^\s*#?\s*(RPGPE_\w+_ARGS)=(.*)$", raw)
        if m and m.group(1) in owners:
            found.append(Invocation(f"deploy/systemd/rpgpe.env.example: {m.group(1)}",
                                    owners[m.group(1)], m.group(2).split()))
    return found


def expand_exec_start(name, env, specifiers):
    """ExecStart as systemd runs it: %-specifiers, ${VAR} (one word), $VAR (split words)."""
    out = []
    for w in exec_start_words(name):
        w = re.sub(r"%(.)", lambda m: "%" if m.group(1) == "%" else specifiers[m.group(1)], w)
        m = re.fullmatch(r"\$([A-Za-z_]\w*)", w)
        if m:
            out += env.get(m.group(1), "").split()
            continue
        out.append(re.sub(r"\$\{([A-Za-z_]\w*)\}", lambda m: env.get(m.group(1), ""), w))
    return out


# --------------------------------------------------------------------------------------------
# README


def readme_invocations():
    text = read("deploy", "README.md")
    found = []
    binaries = produced_binaries()
    for block in re.findall(r"```(?:sh|bash|shell|console)\n(.*?)```", text, re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = re.sub(r"^\s*[$#] ", "", line) if line.lstrip().startswith("$ ") else line
            try:
                found += invocations_in_shell("deploy/README.md", line, binaries)
            except ValueError as e:  # unbalanced quotes in a line: report it
                raise AssertionError(f"deploy/README.md: cannot split {line!r}: {e}")
    return found


# --------------------------------------------------------------------------------------------
# The tests


class Files(unittest.TestCase):
    def test_every_yaml_file_parses(self):
        files = yaml_files(*K8S_DIR) + [path("deploy", "docker-compose.yml")]
        for f in files:
            with self.subTest(file=rel(f)):
                docs = load_all(f)
                self.assertTrue(docs, f"{rel(f)} is empty")
                for d in docs:
                    self.assertIsInstance(d, (dict, list), f"{rel(f)}: {d!r}")

    def test_every_k8s_file_is_used(self):
        """Each YAML file in deploy/k8s is a kustomization, a resource or a patch of one."""
        used = set()
        for f in yaml_files(*K8S_DIR):
            d = os.path.dirname(f)
            if os.path.basename(f) in ("kustomization.yaml", "kustomization.yml"):
                used.add(f)
                k = kustomization(d)
                for r in k.get("resources", []) + k.get("components", []):
                    used.add(os.path.normpath(os.path.join(d, r)))
                for p in k.get("patches", []) + k.get("patchesStrategicMerge", []):
                    used.add(os.path.normpath(os.path.join(d, p["path"] if isinstance(p, dict)
                                                           else p)))
        for f in yaml_files(*K8S_DIR):
            self.assertIn(os.path.normpath(f), used, f"{rel(f)} is in no kustomization")

    def test_k8s_resources_have_kind_and_name(self):
        for f in yaml_files(*K8S_DIR):
            for d in load_all(f):
                if isinstance(d, list):  # a JSON patch
                    for op in d:
                        self.assertIn(op.get("op"), ("add", "remove", "replace", "test",
                                                     "move", "copy"), f"{rel(f)}: {op}")
                        self.assertTrue(op.get("path", "").startswith("/"), f"{rel(f)}: {op}")
                    continue
                for key in ("apiVersion", "kind"):
                    self.assertIn(key, d, f"{rel(f)}: document without {key}")
                if d["kind"] not in ("Kustomization", "Component"):
                    self.assertTrue(d.get("metadata", {}).get("name"), f"{rel(f)}: no name")

    def test_binaries_are_built(self):
        self.assertEqual(produced_binaries(), {CLI, *DAEMONS},
                         "targets built into bin/ (CMake RUNTIME_OUTPUT_DIRECTORY)")
        for b in produced_binaries():
            self.assertTrue(os.access(os.path.join(BIN, b), os.X_OK), f"{BIN}/{b} is missing")


class KubernetesStructure(unittest.TestCase):
    def test_static_manifests(self):
        check_k8s_objects(self, static_k8s_objects(), "deploy/k8s")

    def test_kustomize_renders(self):
        if not shutil.which("kubectl"):
            self.skipTest("kubectl is not on PATH: `kubectl kustomize deploy/k8s` not run")
        rendered = kubectl_kustomize(path(*K8S_DIR))
        check_k8s_objects(self, rendered, "kubectl kustomize deploy/k8s")
        problems = missing_flags(k8s_invocations(rendered, "kubectl kustomize deploy/k8s"))
        if problems:
            self.fail("flags missing from --help:\n  " + "\n  ".join(problems))

    def test_kustomize_renders_mtls_component(self):
        """The commented `components: [mtls]` of deploy/k8s/kustomization.yaml, uncommented."""
        if not shutil.which("kubectl"):
            self.skipTest("kubectl is not on PATH: the mTLS component is not rendered")
        with tempfile.TemporaryDirectory() as tmp:
            copy = os.path.join(tmp, "k8s")
            shutil.copytree(path(*K8S_DIR), copy)
            kfile = os.path.join(copy, "kustomization.yaml")
            with open(kfile, encoding="utf-8") as f:
                text = f.read()
            enabled = re.sub(r"^# components:\n#   - mtls$", "components:\n  - mtls", text,
                             flags=re.M)
            self.assertNotEqual(enabled, text, "deploy/k8s/kustomization.yaml: the commented "
                                               "'# components:\\n#   - mtls' lines")
            with open(kfile, "w", encoding="utf-8") as f:
                f.write(enabled)
            rendered = kubectl_kustomize(copy)
        label = "deploy/k8s with components: [mtls]"
        check_k8s_objects(self, rendered, label)
        invocations = k8s_invocations(rendered, label)
        for inv in invocations:
            self.assertIn("--mtls", inv.flags(), f"{inv.where}: --mtls")
        problems = missing_flags(invocations)
        if problems:
            self.fail("flags missing from --help:\n  " + "\n  ".join(problems))


class Flags(unittest.TestCase):
    """Every --flag a deployment file passes is in that binary's --help."""

    def check(self, invocations, what):
        self.assertTrue(invocations, f"no invocations found in {what}")
        problems = missing_flags(invocations)
        if problems:
            self.fail("flags missing from --help:\n  " + "\n  ".join(problems))

    def test_dockerfile(self):
        self.check(dockerfile().invocations(), "deploy/Dockerfile")

    def test_compose(self):
        self.check(compose_invocations(), "deploy/docker-compose.yml")

    def test_k8s(self):
        self.check(k8s_invocations(static_k8s_objects(), "deploy/k8s")
                   + json_patch_flag_invocations(), "deploy/k8s")

    def test_systemd(self):
        self.check(systemd_invocations(), "deploy/systemd")

    def test_readme(self):
        self.check(readme_invocations(), "deploy/README.md")


class Binaries(unittest.TestCase):
    """The deployment files name exactly the binaries the build produces."""

    def test_dockerfile_copies_the_build_output(self):
        df = dockerfile()
        build_stage = df.stages[0]
        self.assertEqual(len(df.stages), 2, "a build stage and a runtime stage")
        runs = " ".join(df.all("RUN", build_stage))
        self.assertIn("deploy/install-deps.sh", runs, "the build stage uses install-deps.sh")
        self.assertIn("deploy/install-deps.sh --build-only", runs,
                      "the build stage installs only what the binaries need")
        m = re.search(r"cmake -S \. -B (\S+)", runs)
        self.assertTrue(m, "the build stage configures with cmake -S . -B BUILD_DIR")
        self.assertIn("-DRPGPE_BUILD_TESTS=OFF", runs, "the image builds no tests")
        target_runs = [r for r in df.all("RUN", build_stage) if "--target" in r]
        self.assertEqual(len(target_runs), 1, "one RUN of the build stage builds --target ...")
        targets = re.search(r"--target((?:\s+[\w-]+)+)\s*$", target_runs[0])
        self.assertTrue(targets, "--target BINARY... ends the build's RUN")
        self.assertEqual(set(targets.group(1).split()), set(produced_binaries()),
                         "the build stage builds exactly the binaries it copies")
        copies = df.copies_from(build_stage["name"])
        self.assertEqual(len(copies), 1, "one COPY --from=<build stage>")
        sources, dest = copies[0]
        self.assertEqual({os.path.basename(s) for s in sources}, set(produced_binaries()))
        self.assertEqual({os.path.dirname(s) for s in sources}, {m.group(1) + "/bin"},
                         "COPY takes the binaries from the build stage's BUILD_DIR/bin")
        self.assertEqual(dest.rstrip("/"), "/usr/local/bin")
        for inv in df.invocations():
            self.assertIn(inv.binary, produced_binaries())

    def test_commands_name_built_binaries(self):
        sources = {
            "deploy/docker-compose.yml": compose_invocations(),
            "deploy/k8s": k8s_invocations(static_k8s_objects(), "deploy/k8s"),
            "deploy/systemd": [i for i in systemd_invocations() if hasattr(i, "unit")],
        }
        for where, invocations in sources.items():
            self.assertEqual({i.binary for i in invocations}, set(DAEMONS),
                             f"{where}: runs the coordinator and the worker")
        for name, service in compose()["services"].items():
            self.assertTrue(
                [i for i in compose_invocations() if i.service == name],
                f"compose service {name} runs none of {sorted(produced_binaries())}")
        for inv in sources["deploy/systemd"]:
            self.assertEqual(inv.path, f"/usr/local/bin/{inv.binary}",
                             f"{inv.where}: the path the Dockerfile and README install to")


def install_deps_packages():
    """The Debian packages deploy/install-deps.sh installs without --build-only."""
    text = read("deploy", "install-deps.sh")
    packages = set()
    for block in re.findall(r"(?:packages=\(|packages\+=\()(.*?)\n\s*\)", text, re.S):
        for line in block.splitlines():
            packages.update(line.split("#", 1)[0].split())
    return packages


class InstallDeps(unittest.TestCase):
    """What tests/check-tools.sh requires, deploy/install-deps.sh installs."""

    # Installed on every Debian 12 machine, or pulled in by a package the script names.
    PROVIDED = {"util-linux": "essential", "gcc": "a dependency of g++",
                "python3": "a dependency of python3-venv"}

    def test_every_checked_tool_is_installed_by_install_deps(self):
        listed = subprocess.run(["bash", path("tests", "check-tools.sh"), "--list"],
                                capture_output=True, text=True, check=True).stdout
        needed = {line.split()[1] for line in listed.splitlines() if line.strip()}
        self.assertIn("iptables", needed, "netavark needs the iptables command")
        installed = install_deps_packages()
        self.assertIn("libgrpc++-dev", installed, "install-deps.sh's package list was parsed")
        for package in sorted(needed):
            if package in self.PROVIDED:
                continue
            self.assertIn(package, installed,
                          f"tests/check-tools.sh needs {package}; deploy/install-deps.sh "
                          "does not install it")


class Ports(unittest.TestCase):
    """50051 (coordinator), 8081 (health) agree everywhere; workers listen on nothing else."""

    def roles(self, invocations):
        coordinator = [i for i in invocations if i.binary == "rpgpe-coordinator"]
        worker = [i for i in invocations if i.binary == "rpgpe-worker"]
        self.assertEqual((len(coordinator), len(worker)), (1, 1), f"{invocations}")
        return coordinator[0], worker[0]

    def test_ports_agree(self):
        exposed = dockerfile().exposed()
        seen = {}  # role -> {port: [where]}

        def note(role, port, where):
            seen.setdefault(role, {}).setdefault(port, []).append(where)

        for label, invocations in (
                ("compose", compose_invocations()),
                ("k8s", k8s_invocations(static_k8s_objects(), "k8s"))):
            c, w = self.roles(invocations)
            note("coordinator", port_of(c.value("--listen")), label)
            self.assertIsNone(w.value("--listen"), f"{label}: workers dial out, no --listen")
            note("health", port_of(c.value("--health-listen")), label)
            note("health", port_of(w.value("--health-listen")), label)
            self.assertEqual(port_of(w.value("--coordinator")), port_of(c.value("--listen")),
                             f"{label}: worker --coordinator port")
        env = {**unit_environment("rpgpe-coordinator.service"), **env_example()}
        listen = expand_exec_start("rpgpe-coordinator.service", env, {"d": "/c"})
        note("coordinator", port_of(Invocation("", "", listen[1:]).value("--listen")), "systemd")
        note("coordinator", port_of(unit_environment("rpgpe-coordinator.service")
                                    ["RPGPE_COORDINATOR_LISTEN"]), "systemd default")
        note("coordinator", port_of(unit_environment("rpgpe-worker@.service")
                                    ["RPGPE_COORDINATOR"]), "systemd worker default")
        note("coordinator", port_of(env_example()["RPGPE_COORDINATOR"]), "rpgpe.env.example")
        for role, ports in seen.items():
            self.assertEqual(len(ports), 1, f"{role} port differs between files: {ports}")
        ports = {role: next(iter(p)) for role, p in seen.items()}
        self.assertEqual(exposed, set(ports.values()),
                         f"Dockerfile EXPOSE {sorted(exposed)} vs the ports used {ports}")
        self.assertEqual(ports, {"coordinator": 50051, "health": 8081})

    def test_compose_wiring(self):
        services = compose()["services"]
        c, w = self.roles(compose_invocations())
        self.assertEqual(host_of(w.value("--coordinator")), c.service,
                         "worker --coordinator is the coordinator's service name")
        published = [str(p) for p in services[c.service].get("ports", [])]
        self.assertEqual(published, [f"127.0.0.1:{port_of(c.value('--listen'))}:"
                                     f"{port_of(c.value('--listen'))}"],
                         "the coordinator's port is published on loopback only")
        self.assertFalse(services[w.service].get("ports"),
                         "workers publish no ports (else --scale conflicts)")
        # Scaled workers dial the coordinator and need no address of their own.
        self.assertIsNone(w.value("--listen"), "worker --listen")
        for inv in (c, w):
            health = port_of(inv.value("--health-listen"))
            test = services[inv.service].get("healthcheck", {}).get("test", [])
            test = test if isinstance(test, str) else " ".join(test)  # string form: CMD-SHELL
            self.assertIn(str(health), test, f"{inv.service}: healthcheck on the health port")
            declared = compose().get("secrets", {})
            for flag in FILE_FLAGS:
                file = inv.value(flag)
                self.assertIsNotNone(file, f"{inv.service}: {flag}")
                self.assertEqual(os.path.dirname(file), "/run/secrets", f"{inv.service}: {flag}")
                secret = os.path.basename(file)
                self.assertIn(secret, services[inv.service].get("secrets", []),
                              f"{inv.service}: {flag} {file}: the service lacks the secret")
                self.assertIn(secret, declared, f"{flag}: secret {secret} is not declared")
        db_dir = os.path.dirname(c.value("--db"))
        volumes = [v.split(":") for v in services[c.service].get("volumes", [])]
        self.assertIn(db_dir, [v[1] for v in volumes], "a volume on the --db directory")
        named = [v[0] for v in volumes if v[1] == db_dir][0]
        self.assertIn(named, compose().get("volumes", {}), "the --db volume is a named volume")
        self.assertEqual(dockerfile().all("WORKDIR", dockerfile().final)[-1], db_dir,
                         "the image's WORKDIR (owned by rpgpe) is the --db directory, so a new "
                         "named volume starts with that owner")
        for name, service in services.items():
            build = service.get("build", {})
            if build:
                self.assertEqual(os.path.normpath(os.path.join(path("deploy"), build["context"])),
                                 os.path.normpath(SOURCE), f"{name}: build context")
                self.assertEqual(build["dockerfile"], "deploy/Dockerfile", f"{name}: dockerfile")

    def test_systemd_wiring(self):
        c = [i for i in systemd_invocations() if getattr(i, "unit", "") ==
             "rpgpe-coordinator.service"][0]
        state = unit_values("rpgpe-coordinator.service", "Service", "StateDirectory")
        self.assertEqual(state, ["rpgpe"])
        self.assertEqual(os.path.dirname(c.value("--db")), "/var/lib/rpgpe",
                         "--db is in StateDirectory")
        for name in unit_files():
            credentials = {v.split(":", 1)[0] for v in
                           unit_values(name, "Service", "LoadCredential")}
            for w in exec_start_words(name):
                for cred in re.findall(r"%d/([\w.-]+)", w):
                    self.assertIn(cred, credentials, f"{name}: %d/{cred} has no LoadCredential")
            self.assertEqual(unit_values(name, "Service", "User"), ["rpgpe"], name)
        w = [i for i in systemd_invocations() if getattr(i, "unit", "") ==
             "rpgpe-worker@.service"][0]
        self.assertIsNone(w.value("--listen"), "workers dial out, no --listen")
        self.assertIn("%i", w.value("--name"), "worker --name carries the instance")


class Image(unittest.TestCase):
    def test_base_images_and_user(self):
        df = dockerfile()
        for s in df.stages:
            self.assertEqual(s["from"], "debian:bookworm-slim")
        user = df.user()
        self.assertIsNotNone(user, "USER in the final stage")
        uid = user.split(":")[0]
        self.assertRegex(uid, r"^[1-9]\d*$", "a numeric non-root USER (runAsNonRoot)")
        runs = " ".join(df.all("RUN", df.final))
        self.assertRegex(runs, rf"useradd\b[^&]*--uid {uid}\b[^&]*\brpgpe\b", "the rpgpe user")
        self.assertIn("--no-install-recommends", runs)

    def test_runtime_packages_match_ldd(self):
        """The final stage installs exactly the packages that own the binaries' libraries."""
        if not shutil.which("ldd") or not shutil.which("dpkg-query"):
            self.skipTest("ldd or dpkg-query missing: runtime packages not derived")
        libraries = set()
        for b in produced_binaries():
            r = subprocess.run(["ldd", os.path.join(BIN, b)], capture_output=True, text=True,
                               timeout=30)
            self.assertEqual(r.returncode, 0, r.stderr)
            for line in r.stdout.splitlines():
                self.assertNotIn("not found", line, f"{b}: {line.strip()}")
                m = re.search(r"=>\s+(/\S+)", line)
                if m:
                    libraries.add(m.group(1))
        candidates = {}
        for lib in libraries:
            spellings = {lib, os.path.realpath(lib)}
            for c in list(spellings):  # merged /usr: dpkg may know either spelling
                spellings.add(c[4:] if c.startswith("/usr/") else "/usr" + c)
            candidates[lib] = spellings
        # One dpkg-query for all of them (it exits 1 when some spelling is unknown).
        r = subprocess.run(["dpkg-query", "-S"] + sorted(set().union(*candidates.values())),
                           capture_output=True, text=True, timeout=60)
        owners = {}
        for line in r.stdout.splitlines():
            package, _, file = line.partition(": ")
            owners[file.strip()] = package.split(",")[0].split(":")[0].strip()
        needed = set()
        for lib, spellings in sorted(candidates.items()):
            owner = next((owners[s] for s in sorted(spellings) if s in owners), None)
            if owner is None:
                self.skipTest(f"{lib} belongs to no Debian package (not a Debian 12 build?)")
            needed.add(owner)
        if any(SANITIZER_PACKAGE.match(p) for p in needed):
            # The sanitizer runtimes pull in libraries of their own (e.g.
            # libatomic1); the image is built from a regular build, whose run
            # of this test checks the list.
            self.skipTest("sanitizer build: runtime packages are checked on the regular build")
        needed = needed - BASE_PACKAGES
        listed = set(dockerfile().apt_packages(dockerfile().final))
        self.assertEqual(listed, needed,
                         f"Dockerfile runtime packages: missing {sorted(needed - listed)}, "
                         f"not needed {sorted(listed - needed)}")

    def test_dockerignore_keeps_the_sources(self):
        patterns = []
        for raw in read(".dockerignore").splitlines():
            line = raw.strip()
            if line and not line.startswith("#"):
                patterns.append(line.lstrip("/"))

        def regex(p):
            out = ""
            i = 0
            while i < len(p):
                if p.startswith("**/", i):
                    out, i = out + "(?:.*/)?", i + 3
                elif p.startswith("**", i):
                    out, i = out + ".*", i + 2
                elif p[i] == "*":
                    out, i = out + "[^/]*", i + 1
                elif p[i] == "?":
                    out, i = out + "[^/]", i + 1
                else:
                    out, i = out + re.escape(p[i]), i + 1
            return re.compile(out + "(?:/.*)?$")

        compiled = [regex(p) for p in patterns if not p.startswith("!")]
        must_stay = ["CMakeLists.txt", "deploy/install-deps.sh", "deploy/build.sh",
                     "deploy/Dockerfile"]
        for top in ("common", "service", "proto", "transport", "daemon", "server", "worker",
                    "experiments", "client", "python", "tests"):
            for root, dirs, files in os.walk(path(top)):
                must_stay += [rel(os.path.join(root, f)) for f in files]
        for f in must_stay:
            for r in compiled:
                self.assertIsNone(r.match(f), f".dockerignore excludes {f}, which the build needs")
        for f in ("deploy/secrets/tls.key", ".git/config", "build/bin/rpgpe"):
            self.assertTrue(any(r.match(f) for r in compiled), f".dockerignore keeps {f}")


class SystemdVerify(unittest.TestCase):
    def test_systemd_analyze_verify(self):
        if not shutil.which("systemd-analyze"):
            self.skipTest("systemd-analyze is not on PATH: units not verified")
        with tempfile.TemporaryDirectory() as tmp:
            units = []
            for name in unit_files():
                text = read(*SYSTEMD_DIR, name)
                # The built binaries stand in for /usr/local/bin, so "not executable" means a
                # wrong path, not a missing install.
                text = text.replace("/usr/local/bin/", os.path.abspath(BIN) + "/")
                with open(os.path.join(tmp, name), "w", encoding="utf-8") as f:
                    f.write(text)
                units.append(os.path.join(tmp, name.replace("@.", "@50052.")))
            r = subprocess.run(["systemd-analyze", "verify"] + units, capture_output=True,
                               text=True, timeout=60)
        ours = [l for l in (r.stdout + r.stderr).splitlines()
                if "rpgpe" in l and l.strip()]
        others = [l for l in (r.stdout + r.stderr).splitlines() if l.strip() and l not in ours]
        if others:
            print("systemd-analyze verify, about other units (ignored):\n  " +
                  "\n  ".join(others), file=sys.stderr)
        self.assertEqual(ours, [], "systemd-analyze verify complains about the units")
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)


# --------------------------------------------------------------------------------------------
# The daemons started with each deployment's own arguments.


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rewrite(inv, files, ports, workdir):
    """inv's arguments, runnable here: files from `files`, loopback ports from `ports`."""
    args = list(inv.args)
    out = []
    i = 0
    while i < len(args):
        a = args[i]
        flag, eq, value = a.partition("=")
        takes_value = not eq and i + 1 < len(args) and not args[i + 1].startswith("--")
        if not eq and takes_value:
            value = args[i + 1]
        new = value
        if flag in FILE_FLAGS:
            new = files[flag]
        elif flag == "--db":
            new = os.path.join(workdir, "jobs.db")
        elif flag in ("--listen", "--health-listen"):
            # Keep the host (0.0.0.0 exercises the "beyond loopback" rules); move the port.
            new = f"{host_of(value)}:{ports[(inv.binary, flag)]}"
        elif flag == "--coordinator":
            new = f"127.0.0.1:{ports[('rpgpe-coordinator', '--listen')]}"
        elif flag == "--name":
            new = "deploy-test-worker"
        if eq:
            out.append(f"{flag}={new}")
        elif takes_value and flag.startswith("--"):
            out += [flag, new]
            i += 1
        else:
            out.append(a)
        i += 1
    if inv.value("--listen") is None and inv.value("--health-listen") is None:
        return out  # a worker without a health port: nothing to write
    return out + ["--port-file", os.path.join(workdir, inv.binary + ".port")]


def h2c_unary(port, method, message=b"", timeout=5.0):
    """One unary gRPC call in plaintext HTTP/2 (what the kubelet's gRPC probe does), with
    the standard library only. Returns the response message, or None when the call ended
    without one (an error status: trailers only, reset, GOAWAY)."""

    def frame(kind, flags, stream, payload=b""):
        return (len(payload).to_bytes(3, "big") + bytes([kind, flags])
                + stream.to_bytes(4, "big") + payload)

    def literal(index, value):  # HPACK literal without indexing, indexed name (< 15)
        return bytes([index, len(value)]) + value.encode()

    headers = (b"\x83\x86"  # :method POST, :scheme http
               + literal(4, method) + literal(1, f"127.0.0.1:{port}")
               + b"\x0f\x10" + bytes([len("application/grpc")]) + b"application/grpc"
               + b"\x00\x02te\x08trailers")
    body = b"\x00" + len(message).to_bytes(4, "big") + message
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + frame(4, 0, 0)
                  + frame(1, 4, 1, headers) + frame(0, 1, 1, body))
        buf, data = b"", b""
        deadline = time.time() + timeout
        while time.time() < deadline:
            while len(buf) >= 9 and len(buf) >= 9 + int.from_bytes(buf[:3], "big"):
                n = int.from_bytes(buf[:3], "big")
                kind, flags, stream = buf[3], buf[4], int.from_bytes(buf[5:9], "big") & 0x7FFFFFFF
                payload, buf = buf[9:9 + n], buf[9 + n:]
                if kind == 4 and not flags & 1:
                    s.sendall(frame(4, 1, 0))  # SETTINGS ACK
                elif kind == 0 and stream == 1:
                    data += payload
                if kind == 7 or (stream == 1 and (kind == 3 or (kind in (0, 1) and flags & 1))):
                    # GOAWAY, RST_STREAM, or the end of the stream
                    if len(data) >= 5 and kind != 3:
                        return data[5:5 + int.from_bytes(data[1:5], "big")]
                    return None
            chunk = s.recv(65536)
            if not chunk:
                return None
            buf += chunk
    raise AssertionError(f"127.0.0.1:{port} {method}: no answer within {timeout} s")


class Smoke(unittest.TestCase):
    """Each deployment's coordinator and worker arguments, run here for real."""

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix="rpgpe-deploy-test.")
        cls.secrets = os.path.join(cls.tmp, "secrets")
        cls.have_openssl = shutil.which("openssl") is not None
        if cls.have_openssl:
            r = subprocess.run([path("deploy", "gen-secrets.sh"), cls.secrets],
                               capture_output=True, text=True, timeout=60)
            assert r.returncode == 0, f"deploy/gen-secrets.sh failed: {r.stderr}"

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def setUp(self):
        if not self.have_openssl:
            self.skipTest("openssl is not on PATH: no certificates, daemons not started")
        self.procs = []

    def tearDown(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()

    def files(self):
        s = self.secrets
        return {"--auth-token-file": f"{s}/token", "--tls-cert": f"{s}/tls.crt",
                "--tls-key": f"{s}/tls.key", "--tls-ca": f"{s}/ca.crt"}

    def test_gen_secrets_covers_the_names_used(self):
        r = subprocess.run(["openssl", "x509", "-in", f"{self.secrets}/tls.crt", "-noout",
                            "-ext", "subjectAltName,extendedKeyUsage"],
                           capture_output=True, text=True, check=True)
        sans = set(re.findall(r"DNS:([\w.-]+)", r.stdout))
        self.assertIn("TLS Web Client Authentication", r.stdout, "clientAuth for mTLS")
        names = [(i.where, i.value("--tls-server-name")) for i in
                 compose_invocations() + k8s_invocations(static_k8s_objects(), "deploy/k8s") +
                 systemd_invocations() if i.value("--tls-server-name")]
        self.assertTrue(names)
        for where, name in names:
            self.assertIn(name, sans, f"{where}: --tls-server-name {name} is not in the "
                                      f"certificate deploy/gen-secrets.sh makes")
        for secret in compose()["secrets"].values():
            base = os.path.basename(secret["file"])
            self.assertTrue(os.path.exists(os.path.join(self.secrets, base)),
                            f"compose secret file {secret['file']}: gen-secrets.sh makes no {base}")
        for key in ("token", "tls.crt", "tls.key", "ca.crt"):
            self.assertTrue(os.path.exists(os.path.join(self.secrets, key)))

    def start(self, inv, ports, workdir):
        argv = [os.path.join(BIN, inv.binary)] + rewrite(inv, self.files(), ports, workdir)
        log = open(os.path.join(workdir, inv.binary + ".log"), "w+")
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=clean_env())
        p.log, p.argv = log, argv
        self.procs.append(p)
        port_file = os.path.join(workdir, inv.binary + ".port")
        if "--port-file" not in p.argv:
            return p  # the worker registering (run_pair) shows it started
        deadline = time.time() + 30
        while time.time() < deadline:
            if os.path.exists(port_file) and os.path.getsize(port_file) > 0:
                return p
            if p.poll() is not None:
                break
            time.sleep(0.05)
        log.seek(0)
        self.fail(f"{inv.where}: {inv.binary} did not start (exit {p.poll()}) with\n  "
                  f"{' '.join(argv)}\n{log.read()}")

    def run_pair(self, label, coordinator, worker):
        workdir = tempfile.mkdtemp(dir=self.tmp, prefix=re.sub(r"\W", "_", label) + ".")
        ports = {(b, f): free_port() for b in DAEMONS for f in ("--listen", "--health-listen")}
        c = self.start(coordinator, ports, workdir)
        w = self.start(worker, ports, workdir)
        for inv in (coordinator, worker):
            if inv.value("--health-listen"):
                # The kubelet's probe: grpc.health.v1.Health/Check in plaintext, answered
                # SERVING (field 1 = 1); and the rpgpe services are not reachable there
                # without TLS and token.
                port = ports[(inv.binary, "--health-listen")]
                self.assertEqual(h2c_unary(port, "/grpc.health.v1.Health/Check"), b"\x08\x01",
                                 f"{label}: {inv.binary} --health-listen: Health/Check")
                for method in ("/rpgpe.v1.Coordinator/ListWorkers",
                               "/rpgpe.v1.WorkerHub/Session"):
                    self.assertIsNone(h2c_unary(port, method),
                                      f"{label}: {inv.binary} --health-listen serves {method}")
        # The worker dials in over TLS with the token: `rpgpe workers` lists it.
        cli = [os.path.join(BIN, CLI), "workers", "--output", "json", "--coordinator",
               f"127.0.0.1:{ports[('rpgpe-coordinator', '--listen')]}",
               "--tls-ca", self.files()["--tls-ca"], "--tls-server-name", "rpgpe-coordinator",
               "--auth-token-file", self.files()["--auth-token-file"]]
        if "--mtls" in coordinator.flags():
            cli += ["--tls-cert", self.files()["--tls-cert"],
                    "--tls-key", self.files()["--tls-key"]]
        deadline, out = time.time() + 20, ""
        while time.time() < deadline:
            r = subprocess.run(cli, capture_output=True, text=True, timeout=30, env=clean_env())
            out = r.stdout + r.stderr
            if r.returncode == 0 and json.loads(r.stdout or "{}").get("items"):
                break
            time.sleep(0.2)
        else:
            w.log.seek(0)
            c.log.seek(0)
            self.fail(f"{label}: the worker did not register ({' '.join(cli)}):\n{out}\n"
                      f"--- coordinator\n{c.log.read()}\n--- worker\n{w.log.read()}")
        for p in (w, c):
            p.send_signal(signal.SIGTERM)
            try:
                self.assertEqual(p.wait(timeout=20), 0, f"{label}: {p.argv[0]} exit code")
            except subprocess.TimeoutExpired:
                self.fail(f"{label}: {p.argv[0]} did not stop on SIGTERM")

    def pair(self, invocations):
        c = [i for i in invocations if i.binary == "rpgpe-coordinator"]
        w = [i for i in invocations if i.binary == "rpgpe-worker"]
        self.assertEqual((len(c), len(w)), (1, 1), invocations)
        return c[0], w[0]

    def test_compose_arguments(self):
        self.run_pair("compose", *self.pair(compose_invocations()))

    def test_k8s_arguments(self):
        objects = static_k8s_objects()
        invocations = k8s_invocations(objects, "deploy/k8s")
        for inv in invocations:  # the kubelet's $(VAR) expansion
            inv.args = [re.sub(r"\$\(POD_IP\)", "127.0.0.1",
                               re.sub(r"\$\(POD_NAME\)", "pod", a)) for a in inv.args]
        self.run_pair("k8s", *self.pair(invocations))

    def test_k8s_mtls_arguments(self):
        invocations = k8s_invocations(static_k8s_objects(), "deploy/k8s")
        patches = json_patch_flag_invocations()
        self.assertTrue(patches, "the mTLS patch adds flags")
        for inv in invocations:
            inv.args = [a.replace("$(POD_IP)", "127.0.0.1").replace("$(POD_NAME)", "pod")
                        for a in inv.args]
            for p in patches:
                if p.binary == inv.binary:
                    inv.args += p.args
        self.run_pair("k8s mtls", *self.pair(invocations))

    def test_systemd_arguments(self):
        credentials = os.path.join(self.tmp, "credentials")
        os.makedirs(credentials, exist_ok=True)
        for key, file in (("token", "token"), ("tls.crt", "tls.crt"), ("tls.key", "tls.key"),
                          ("ca.crt", "ca.crt")):
            shutil.copy(os.path.join(self.secrets, file), os.path.join(credentials, key))
        invocations = []
        for name in unit_files():
            env = {**unit_environment(name), **env_example()}
            env = {k: v.replace("%H", socket.gethostname()) for k, v in env.items()}
            words = expand_exec_start(name, env, {"d": credentials, "i": "1",
                                                  "H": socket.gethostname()})
            invocations.append(Invocation(f"deploy/systemd/{name}", os.path.basename(words[0]),
                                          words[1:]))
        self.run_pair("systemd", *self.pair(invocations))


def main():
    global SOURCE, BIN
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", required=True, help="repository root")
    parser.add_argument("--bin", required=True, help="directory of the built binaries")
    args, rest = parser.parse_known_args()
    SOURCE, BIN = os.path.abspath(args.source), os.path.abspath(args.bin)
    unittest.main(argv=[sys.argv[0]] + rest, verbosity=2)


if __name__ == "__main__":
    main()
