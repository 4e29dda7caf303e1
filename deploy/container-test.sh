#!/usr/bin/env bash
# The deployment files, run for real under podman (deploy/README.md "What has been run"):
#
#   1. a Debian 12 base image made with debootstrap from Debian's archive, imported as
#      docker.io/library/debian:bookworm-slim (what deploy/Dockerfile starts FROM);
#   2. deploy/Dockerfile built (podman build --network host: apt-get inside reaches Debian's
#      archive), and the image checked: user 10001, the version label, the three binaries'
#      --version, its size;
#   3. deploy/docker-compose.yml under podman-compose: a coordinator and 3 workers, TLS and the
#      token from deploy/gen-secrets.sh; the CLI on the host reaches the coordinator through the
#      port published on 127.0.0.1;
#   4. a job submitted from the host: its history equals `rpgpe local`'s;
#   5. a second job, during which a worker container is killed and the coordinator container is
#      restarted (its volume keeps the job store): it still finishes with `rpgpe local`'s history;
#   6. the worker of deploy/k8s/worker.yaml started by `podman kube play` (its Deployment's pod
#      spec, with a CPU limit of 1) on the compose network: it joins, and `--threads 0` gives 1
#      rollout thread (the container's CPU limit, not the machine's cores); the same for a plain
#      `podman run --cpus 1`.
#
#   deploy/container-test.sh [BUILD_DIR]    host binaries from BUILD_DIR (default: build)
#
# Exit 0 when everything held, 1 on a failure, 77 when it cannot run here (the reason is
# printed: not root, podman / podman-compose / runc / debootstrap missing). Needs root (rootful
# podman; debootstrap) and network access to Debian's archive while building.
#
# It leaves /etc alone: podman reads a containers.conf of the test's own (CONTAINERS_CONF:
# default_ulimits = [] since podman's default nofile/nproc limits can exceed the machine's hard
# limits, runtime runc since crun refuses hybrid cgroups, network backend netavark, whose
# aardvark-dns resolves one container from another by name; CNI without the dnsname plugin
# does not), and images, containers and networks live in a storage and network directory of
# its own, removed at the end.
#
#   RPGPE_CONTAINER_WORKDIR=DIR   keep the storage (base and built image) in DIR across runs and
#                                 reuse a base image found there (for working on this script)
#   RPGPE_DEBIAN_MIRROR=URL       debootstrap's mirror (default: the host's, from
#                                 /etc/apt/sources.list.d/debian.sources, else deb.debian.org)
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
build_dir=$(cd "${1:-build}" 2>/dev/null && pwd || true)
t0=$(date +%s)

skip() {
  echo "SKIP: container-test: $*"
  exit 77
}
fail() {
  echo "FAIL: container-test: $*" >&2
  exit 1
}
step() { echo "== [$(($(date +%s) - t0)) s] $*"; }

[ "$(id -u)" -eq 0 ] || skip "needs root (rootful podman and debootstrap); run it as root"
for tool in podman podman-compose runc debootstrap catatonit /usr/lib/podman/netavark /usr/lib/podman/aardvark-dns; do
  command -v "$tool" >/dev/null ||
    skip "$tool is not installed (deploy/install-deps.sh installs podman, podman-compose, runc, netavark, aardvark-dns, catatonit and debootstrap)"
done
[ -n "$build_dir" ] && [ -x "$build_dir/bin/rpgpe" ] ||
  fail "no host CLI: build first (deploy/build.sh), or pass the build directory"
rpgpe_bin=$build_dir/bin/rpgpe
version=$("$rpgpe_bin" --version | awk '{print $2}')
revision=$(git -C "$repo" rev-parse HEAD 2>/dev/null || echo unknown)
python=/usr/bin/python3

# --- the test's own podman configuration and storage ---
if [ -n "${RPGPE_CONTAINER_WORKDIR:-}" ]; then
  work=$RPGPE_CONTAINER_WORKDIR
  mkdir -p "$work"
  keep_work=1
else
  work=$(mktemp -d /var/tmp/rpgpe-container-test.XXXXXX)
  keep_work=0
fi
mkdir -p "$work/storage" "$work/run" "$work/networks" "$work/tmp"
cat >"$work/containers.conf" <<EOF
[containers]
default_ulimits = []

[engine]
runtime = "runc"
tmp_dir = "$work/tmp"

[network]
network_backend = "netavark"
network_config_dir = "$work/networks"
EOF
cat >"$work/storage.conf" <<EOF
[storage]
driver = "overlay"
graphroot = "$work/storage"
runroot = "$work/run"
EOF
export CONTAINERS_CONF=$work/containers.conf CONTAINERS_STORAGE_CONF=$work/storage.conf

project=rpgpe-ct-$$
image=localhost/rpgpe:$version
compose=(podman-compose -p "$project" -f "$repo/deploy/docker-compose.yml")
kube_file=$work/kube-worker.yaml
host_out=$(mktemp -d)

cleanup() {
  local rc=$?
  set +e
  if [ $rc -ne 0 ]; then
    echo "-- coordinator log (tail):"
    podman logs --tail 40 "${project}_coordinator_1" 2>&1
    for w in "${project}_worker_1" "${project}_worker_2" "${project}_worker_3" rpgpe-ct-cpus1 \
      $(podman ps -a --filter label=app.kubernetes.io/component=worker --format '{{.Names}}' 2>/dev/null); do
      podman container exists "$w" || continue
      echo "-- $w log (tail):"
      podman logs --tail 10 "$w" 2>&1
    done
  fi
  [ -f "$kube_file" ] && podman kube down "$kube_file" >/dev/null 2>&1
  podman rm -f rpgpe-ct-cpus1 >/dev/null 2>&1
  "${compose[@]}" down -v >/dev/null 2>&1
  podman network rm -f "${project}_default" >/dev/null 2>&1
  podman volume rm -f "${project}_rpgpe-data" >/dev/null 2>&1
  rm -rf "$host_out"
  if [ "$keep_work" = 0 ]; then
    podman rm -af >/dev/null 2>&1
    podman rmi -af >/dev/null 2>&1
    podman system reset --force >/dev/null 2>&1
    rm -rf "$work"
  fi
  echo "container-test: $([ $rc -eq 0 ] && echo passed || echo "failed ($rc)") after $(($(date +%s) - t0)) s"
  exit $rc
}
trap cleanup EXIT

# --- 1. the base image ---
base=docker.io/library/debian:bookworm-slim
base_seconds=0
if [ "$keep_work" = 1 ] && podman image exists "$base"; then
  step "base image: reusing $base from $work"
else
  step "base image: debootstrap --variant=minbase bookworm"
  s=$(date +%s)
  rm -rf "$work/rootfs"
  # The host's Debian mirror (what its apt reaches), unless RPGPE_DEBIAN_MIRROR says otherwise.
  mirror=${RPGPE_DEBIAN_MIRROR:-$(sed -n 's|^URIs: *\(\S*/debian\)/*$|\1|p' \
    /etc/apt/sources.list.d/debian.sources 2>/dev/null | head -1)}
  mirror=${mirror:-http://deb.debian.org/debian}
  nice -n 19 debootstrap --variant=minbase bookworm "$work/rootfs" "$mirror" >"$work/debootstrap.log" 2>&1 ||
    { tail -20 "$work/debootstrap.log"; fail "debootstrap from $mirror failed"; }
  # Like the official image: bookworm, bookworm-updates and bookworm-security (the host's
  # sources when it is a Debian 12 machine with deb822 sources).
  if [ -z "${RPGPE_DEBIAN_MIRROR:-}" ] && grep -q bookworm-security /etc/apt/sources.list.d/debian.sources 2>/dev/null; then
    cp /etc/apt/sources.list.d/debian.sources "$work/rootfs/etc/apt/sources.list.d/debian.sources"
    rm -f "$work/rootfs/etc/apt/sources.list"
  fi
  rm -rf "$work/rootfs/var/cache/apt/archives/"*.deb "$work/rootfs/var/lib/apt/lists/"*
  echo "   debootstrap from $mirror"
  tar -C "$work/rootfs" -c . | podman import - "$base" >/dev/null
  rm -rf "$work/rootfs"
  base_seconds=$(($(date +%s) - s))
  echo "   debootstrap + import: $base_seconds s"
fi

# --- 2. the image ---
step "deploy/publish-image.sh localhost/rpgpe (podman build -f deploy/Dockerfile, version $version)"
s=$(date +%s)
# At nice 19: under ctest the image compiles beside other tests, which keep the CPU they need
# (their waits are timed). --jobs 2: the runtime stage (its apt-get) runs while the build stage
# compiles.
nice -n 19 env RPGPE_ENGINE=podman deploy/publish-image.sh localhost/rpgpe -- --network host \
  --jobs 2 >"$work/build.log" 2>&1 ||
  { tail -40 "$work/build.log"; fail "deploy/publish-image.sh (podman build) failed"; }
build_seconds=$(($(date +%s) - s))
size_bytes=$(podman image inspect --format '{{.Size}}' "$image")
echo "   image built in $build_seconds s; size $((size_bytes / 1000000)) MB ($size_bytes bytes)"
for tag in "$version" "${version%.*}" latest $([ "$revision" != unknown ] && echo "sha-${revision:0:12}"); do
  podman image exists "localhost/rpgpe:$tag" || fail "publish-image.sh did not tag localhost/rpgpe:$tag"
done
want_revision=$(grep -m1 -o 'revision [^)]*' "$work/build.log" | cut -d' ' -f2)
got_revision=$(podman image inspect --format '{{index .Labels "org.opencontainers.image.revision"}}' "$image")
[ -n "$want_revision" ] && [ "$got_revision" = "$want_revision" ] ||
  fail "label org.opencontainers.image.revision is '$got_revision', expected '$want_revision'"

user=$(podman image inspect --format '{{.Config.User}}' "$image")
[ "$user" = "10001:10001" ] || fail "image user is '$user', expected 10001:10001"
uid=$(podman run --rm "$image" id -u)
[ "$uid" = 10001 ] || fail "the container runs as uid $uid, expected 10001"
label=$(podman image inspect --format '{{index .Labels "org.opencontainers.image.version"}}' "$image")
[ "$label" = "$version" ] || fail "label org.opencontainers.image.version is '$label', expected $version"
for b in rpgpe rpgpe-coordinator rpgpe-worker; do
  v=$(podman run --rm "$image" "$b" --version)
  [ "$v" = "$b $version" ] || fail "$b --version in the image printed '$v'"
done
echo "   user 10001:10001 (uid $uid in the container), label version $label, the three binaries print '$version'"

# --- 3. compose: a coordinator and three workers ---
deploy/gen-secrets.sh "$work/secrets" >/dev/null
port=$($python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
export RPGPE_IMAGE=$image RPGPE_SECRETS=$work/secrets RPGPE_PUBLISH=127.0.0.1:$port RPGPE_WORKERS=3
export RPGPE_COORDINATOR=127.0.0.1:$port
step "podman-compose up: coordinator + 3 workers, published on 127.0.0.1:$port"
"${compose[@]}" up -d >"$work/compose-up.log" 2>&1 || { tail -30 "$work/compose-up.log"; fail "podman-compose up failed"; }

cli=("$rpgpe_bin" --tls-ca "$work/secrets/ca.crt" --tls-server-name rpgpe-coordinator
  --auth-token-file "$work/secrets/token")
count_workers() {
  "${cli[@]}" workers --output json 2>/dev/null |
    $python -c 'import json,sys; print(len(json.load(sys.stdin)["items"]))' 2>/dev/null || echo 0
}
wait_workers() {  # N SECONDS
  local deadline=$(($(date +%s) + $2)) n=0
  while [ "$(date +%s)" -lt "$deadline" ]; do
    n=$(count_workers)
    [ "$n" -eq "$1" ] && return 0
    sleep 1
  done
  fail "expected $1 workers, $n joined within $2 s"
}
wait_workers 3 120
echo "   3 workers joined:"
"${cli[@]}" workers | sed 's/^/     /'

# Every iteration record of a service job equals `rpgpe local`'s with the same spec (all fields
# but the wall time, doubles compared as the exact shortest round-trip text).
same_history() {  # JOB LOCAL_JSONL NAME
  "${cli[@]}" history "$1" --output json >"$host_out/$3.service.jsonl"
  $python - "$host_out/$3.service.jsonl" "$2" "$3" <<'EOF'
import json, sys
def records(path):
    out = []
    for line in open(path):
        r = json.loads(line)
        if r.get("type") == "iteration":
            r.pop("seconds", None)
            out.append(r)
    return out
service, local = records(sys.argv[1]), records(sys.argv[2])
if not local:
    sys.exit(f"{sys.argv[3]}: rpgpe local wrote no iteration")
if service != local:
    n = min(len(service), len(local))
    first = next((i for i in range(n) if service[i] != local[i]), n)
    sys.exit(f"{sys.argv[3]}: histories differ: {len(service)} vs {len(local)} records, "
             f"first difference at record {first}")
print(f"   {sys.argv[3]}: {len(service)} iterations, equal to rpgpe local's bit for bit")
EOF
}

# --- 4. a job from the host ---
spec1=(--env mountain-car --method r-pgpe-ob --samples 10 --iterations 20 --seed 11 --test-episodes 5)
step "job 1 (${spec1[*]})"
job1=$("${cli[@]}" submit "${spec1[@]}" --name container-test-1)
"${cli[@]}" watch "$job1" --max-seconds 600 >/dev/null || fail "job 1 ($job1) did not succeed"
"$rpgpe_bin" local "${spec1[@]}" --output json >"$host_out/job1.local.jsonl"
same_history "$job1" "$host_out/job1.local.jsonl" "job 1 ($job1)"

# --- 5. a worker killed and the coordinator restarted during a job ---
# The synthetic environment busy-waits step_us per step (5 ms per episode, 0.1 s of CPU per
# iteration): slow enough to kill a worker and restart the coordinator while the job runs.
spec2=(--env synthetic --env-param step_us=500 --method r-pgpe-ob --samples 20 --iterations 150 --seed 12 --test-episodes 5)
step "job 2 (${spec2[*]}): kill a worker, restart the coordinator"
job2=$("${cli[@]}" submit "${spec2[@]}" --name container-test-2)
iteration_of() {
  "${cli[@]}" status "$1" --output json 2>/dev/null |
    $python -c 'import json,sys; print(json.load(sys.stdin)["iteration"] or 0)' 2>/dev/null || echo 0
}
deadline=$(($(date +%s) + 300))
until [ "$(iteration_of "$job2")" -ge 10 ]; do
  [ "$(date +%s)" -lt "$deadline" ] || fail "job 2 made no progress"
  sleep 0.5
done
echo "   at iteration $(iteration_of "$job2"): podman kill ${project}_worker_2"
podman kill "${project}_worker_2" >/dev/null
until [ "$(iteration_of "$job2")" -ge 30 ]; do
  [ "$(date +%s)" -lt "$deadline" ] || fail "job 2 made no progress after the worker was killed"
  sleep 0.5
done
before=$(iteration_of "$job2")
echo "   at iteration $before: podman restart ${project}_coordinator_1"
podman restart "${project}_coordinator_1" >/dev/null
"${cli[@]}" watch "$job2" --reconnect-seconds 120 --max-seconds 900 >/dev/null ||
  fail "job 2 ($job2) did not succeed after the restart"
# (Into a file first: grep -q would close the pipe early, and pipefail would call that a failure.)
podman logs "${project}_coordinator_1" >"$work/coordinator.log" 2>&1
resumed=$(grep -o "job $job2 resumes from iteration [0-9]*" "$work/coordinator.log") ||
  fail "the restarted coordinator's log does not say it recovered job 2"
echo "   the restarted coordinator's log: \"$resumed\""
[ "$before" -lt 150 ] || fail "job 2 had finished before the coordinator was restarted"
"$rpgpe_bin" local "${spec2[@]}" --output json >"$host_out/job2.local.jsonl"
same_history "$job2" "$host_out/job2.local.jsonl" "job 2 ($job2)"

# --- 6. Kubernetes' worker pod spec under podman kube play, and a CPU limit of 1 ---
worker_names() { "${cli[@]}" workers --output json | $python -c 'import json,sys
for w in json.load(sys.stdin)["items"]: print(w["name"])'; }
# "THREADS NAME" of the one worker that joined after the names in file $1 were listed.
new_worker_threads() {
  "${cli[@]}" workers --output json 2>/dev/null | $python -c 'import json,sys
old = set(open(sys.argv[1]).read().split())
new = [w for w in json.load(sys.stdin)["items"] if w["name"] not in old]
print(new[0]["threads"], new[0]["name"]) if len(new) == 1 else print("none")' "$1" 2>/dev/null ||
    echo none
}
wait_new_worker() {  # NAMES_FILE WHAT
  local deadline=$(($(date +%s) + 90)) got
  while :; do
    got=$(new_worker_threads "$1")
    [ "$got" != none ] && { echo "$got"; return 0; }
    [ "$(date +%s)" -lt "$deadline" ] || fail "$2 did not join within 90 s"
    sleep 1
  done
}
network=${project}_default

step "podman run --cpus 1 rpgpe-worker --threads 0"
worker_names >"$work/names-before"
# The files one by one, as compose mounts its secrets (the directory itself is 0700, root's).
podman run -d --name rpgpe-ct-cpus1 --network "$network" --cpus 1 \
  $(for f in token tls.crt tls.key ca.crt; do echo "-v $work/secrets/$f:/secrets/$f:ro"; done) \
  "$image" rpgpe-worker --coordinator coordinator:50051 \
  --threads 0 --auth-token-file /secrets/token --tls-cert /secrets/tls.crt \
  --tls-key /secrets/tls.key --tls-ca /secrets/ca.crt --tls-server-name rpgpe-coordinator >/dev/null
got=$(wait_new_worker "$work/names-before" "the --cpus 1 worker")
t=${got%% *}
echo "   --cpus 1: worker ${got#* } announces $t rollout thread(s) (this machine has $(nproc) CPUs)"
[ "$t" = 1 ] || fail "--threads 0 under --cpus 1 gave $t threads"
podman rm -f rpgpe-ct-cpus1 >/dev/null

step "podman kube play: deploy/k8s/worker.yaml's Deployment (1 replica, CPU limit 1)"
# The Deployment as Kubernetes gets it, but: 1 replica, a CPU limit of 1, the test's image, the
# name rpgpe-coordinator (the coordinator's Service in deploy/k8s) mapped to the compose
# coordinator's address (hostAliases), and the two Secret volumes as hostPath directories
# holding the same files with the Secret's mode (0440) and the pod's fsGroup (10001). kube play
# has no Secret kind, and podman 4.3.1's secret volumes crash it (a nil pointer in
# VolumeFromSecret when a Deployment mounts one).
coordinator_ip=$(podman inspect --format "{{(index .NetworkSettings.Networks \"$network\").IPAddress}}" \
  "${project}_coordinator_1")
install -d -m 0750 -g 10001 "$work/k8s-secrets/token" "$work/k8s-secrets/tls"
install -m 0440 -g 10001 "$work/secrets/token" "$work/k8s-secrets/token/token"
install -m 0440 -g 10001 "$work/secrets/tls.crt" "$work/secrets/tls.key" "$work/secrets/ca.crt" \
  "$work/k8s-secrets/tls/"
$python - "$repo/deploy/k8s/worker.yaml" "$work/k8s-secrets" "$image" "$coordinator_ip" \
  "$kube_file" <<'EOF'
import sys, yaml
src, secrets, image, coordinator_ip, out = sys.argv[1:]
docs = [d for d in yaml.safe_load_all(open(src)) if d]
(deploy,) = [d for d in docs if d.get("kind") == "Deployment"]
deploy["spec"]["replicas"] = 1
deploy["metadata"].pop("namespace", None)
pod = deploy["spec"]["template"]["spec"]
pod["hostAliases"] = [{"ip": coordinator_ip, "hostnames": ["rpgpe-coordinator"]}]
(c,) = pod["containers"]
c["image"] = image
c["imagePullPolicy"] = "Never"
c.setdefault("resources", {}).setdefault("limits", {})["cpu"] = "1"
by_secret = {"rpgpe-auth": "token", "rpgpe-tls": "tls"}
for v in pod["volumes"]:
    name = v.pop("secret")["secretName"]
    v["hostPath"] = {"path": f"{secrets}/{by_secret[name]}", "type": "Directory"}
yaml.safe_dump(deploy, open(out, "w"), sort_keys=False)
EOF
worker_names >"$work/names-before"
podman kube play --network "$network" "$kube_file" >"$work/kube-play.log" 2>&1 ||
  { cat "$work/kube-play.log"; fail "podman kube play failed"; }
got=$(wait_new_worker "$work/names-before" "the kube-played worker")
t=${got%% *}
echo "   the kube-played worker ${got#* } joined with $t rollout thread(s):"
"${cli[@]}" workers | sed 's/^/     /'
[ "$t" = 1 ] || fail "--threads 0 under a CPU limit of 1 gave $t threads"
# Its default name is HOSTNAME-PID, and the pod's host name is the pod's name.
[[ ${got#* } == rpgpe-worker* ]] || fail "the kube-played worker is named '${got#* }', not after its pod"

echo "SUMMARY: base image $base_seconds s, image build $build_seconds s, whole test $(($(date +%s) - t0)) s; image $((size_bytes / 1000000)) MB"
