#!/usr/bin/env bash
# Runs deploy/slurm/rpgpe.sbatch for real through a SLURM cluster that this script starts on
# this machine (slurmctld, and one slurmd per node: RPGPE_SLURM_TEST_NODES, default 2, all on
# this host), as four batch jobs:
#   1. sbatch -N NODES with a spec from RPGPE_* variables and arguments: the job COMPLETED with
#      exit code 0; one worker per node joined (workers.json, worker-<node>.log) and the workers
#      ran the rollouts; the history it copied out (`rpgpe history --output json`) equals, line
#      for line and bit for bit, `rpgpe local --output json` run here with the same flags (the
#      iteration lines, "seconds" aside; the comparison of tests/distributed_test.cc), `rpgpe
#      result` equals local's final result line, the CSV has one row per iteration; the
#      coordinator served TLS with a bearer token on the node's address.
#   2. a spec the coordinator rejects (--samples 0): FAILED with exit code 2, the error names
#      the field.
#   3. scancel while it runs (on 2+ nodes with RPGPE_FIRST_NODE_WORKER=0: no worker on the
#      first node): CANCELLED.
#   4. SIGTERM to the batch script alone (scancel --batch --signal=TERM, what
#      --signal=B:TERM@120 does before the time limit): the history so far is copied out.
# After each: no process of the job is left, the coordinator and every worker logged a clean
# stop, the node-local work directory (job store, key, token) is gone, jobs.db was copied out.
#
#   deploy/slurm/slurm-test.sh [BUILD_DIR]        (default: build; needs bin/rpgpe*)
#
# Needs root (slurmd runs the job's processes; SlurmUser=root), slurm-wlm (slurmctld, slurmd,
# sbatch, srun, scontrol, squeue, scancel) and munge (munged, mungekey). When one is missing it
# prints "SKIP: <reason>" and exits 0; the caller decides what a skip means (ctest reports it
# as skipped).
#
# Nothing outside its own temporary directory is touched: its own slurm.conf (SLURM_CONF), its
# own munge key, socket, pid, seed and log files (munged runs as the munge user), its own
# StateSaveLocation, SlurmdSpoolDir and logs, slurmctld and slurmd on free ports picked at
# start. The nodes' address (NodeAddr) is this machine's `hostname` when that name resolves to
# loopback (Debian's /etc/hosts: 127.0.1.1), so that the coordinator binds a node's name, as on
# a real cluster; else 127.0.0.1 (RPGPE_SLURM_TEST_NODE_ADDR overrides it). Nothing outside
# 127.0.0.0/8 is used. Every daemon it starts is stopped by pid on exit (trap), and any
# slurmstepd left over from its cluster (found by the SLURM_CONF in its environment) too.
# Every wait has a deadline; on failure the daemons' log tails are printed.
#
# Environment: RPGPE_SLURM_TEST_KEEP=1 keeps the temporary directory;
# RPGPE_SLURM_TEST_ITERATIONS (default 30) sets job 1's length; RPGPE_SLURM_TEST_NODES (1-9,
# default 2) the number of nodes.
# shellcheck disable=SC2317  # (the functions the traps call are reachable)
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
src=$(cd "$here/../.." && pwd)
build=${1:-$src/build}
bin=$(cd "$build" 2>/dev/null && pwd)/bin

skip() {
  echo "SKIP: $*"
  exit 0
}
fail() {
  echo "FAIL: $*" >&2
  exit 1
}
now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

# --- can it run here? ---
[ "$(id -u)" -eq 0 ] || skip "needs root to run slurmctld/slurmd (SlurmUser=root); running as uid $(id -u)"
for tool in slurmctld slurmd sbatch srun scontrol squeue sinfo scancel; do
  command -v "$tool" >/dev/null || skip "$tool not found (Debian package slurm-wlm)"
done
for tool in munged mungekey; do
  command -v "$tool" >/dev/null || skip "$tool not found (Debian package munge)"
done
command -v setpriv >/dev/null || skip "setpriv not found (Debian package util-linux)"
id munge >/dev/null 2>&1 || skip "no user 'munge' (Debian package munge creates it)"
[ -x /usr/bin/python3 ] || skip "/usr/bin/python3 not found (Debian package python3)"
for b in rpgpe rpgpe-coordinator rpgpe-worker; do
  [ -x "$bin/$b" ] || fail "$bin/$b not found: build first (ninja -C $build rpgpe rpgpe-coordinator rpgpe-worker)"
done
n_nodes=${RPGPE_SLURM_TEST_NODES:-2}
[[ $n_nodes =~ ^[1-9]$ ]] || fail "RPGPE_SLURM_TEST_NODES must be in [1, 9], got '$n_nodes'"
node=$(hostname -s)
node_addr=${RPGPE_SLURM_TEST_NODE_ADDR:-}
if [ -z "$node_addr" ]; then
  case "$(getent ahostsv4 "$node" | awk 'NR == 1 { print $1 }')" in
    127.*) node_addr=$node ;;
    *) node_addr=127.0.0.1 ;;  # the name is not loopback: do not use it
  esac
fi
case "$(getent ahostsv4 "$node_addr" | awk 'NR == 1 { print $1 }')" in
  127.*) ;;
  *) fail "node address $node_addr does not resolve to 127.0.0.0/8" ;;
esac

# --- the cluster's files, all under one temporary directory ---
tmp=$(mktemp -d /tmp/rpgpe-slurm.XXXXXX)
chmod 0755 "$tmp"  # munged (user munge) must reach its directory inside
pids=()            # daemons started here, stopped in reverse order
jobs_submitted=()

# The pids of slurmstepd processes of this cluster: their environment (inherited from the
# slurmd started here) names this cluster's slurm.conf.
stepd_pids() {
  local p
  for p in /proc/[0-9]*; do
    [ "$({ cat "$p/comm"; } 2>/dev/null)" = slurmstepd ] || continue
    { tr '\0' '\n' <"$p/environ"; } 2>/dev/null | grep -qx "SLURM_CONF=$tmp/slurm.conf" &&
      echo "${p#/proc/}"
  done
  return 0
}

stop_pid() {  # PID NAME: SIGTERM, up to 20 s, then SIGKILL
  local pid=$1 name=$2
  kill -0 "$pid" 2>/dev/null || return 0
  kill -TERM "$pid" 2>/dev/null || true
  for _ in $(seq 1 200); do
    kill -0 "$pid" 2>/dev/null || return 0
    # Reap it if it is our child; a daemon that forked away is polled with kill -0.
    sleep 0.1
  done
  echo "cleanup: $name (pid $pid) ignored SIGTERM for 20 s: SIGKILL" >&2
  kill -KILL "$pid" 2>/dev/null || true
}

log_tails() {
  local f
  for f in "$tmp"/log/*.log "$tmp"/job/*.out "$tmp"/job/rpgpe-*/*.log; do
    [ -s "$f" ] || continue
    echo "---- tail of $f" >&2
    tail -n 40 "$f" >&2
  done
}

# The pids of processes that jobs of this cluster ran (they have this cluster's SLURM_CONF and
# a SLURM_JOB_ID in their environment; this script has no SLURM_JOB_ID).
job_pids() {
  local p env_of
  for p in /proc/[0-9]*; do
    env_of=$({ tr '\0' '\n' <"$p/environ"; } 2>/dev/null) || continue
    grep -qx "SLURM_CONF=$tmp/slurm.conf" <<<"$env_of" || continue
    grep -q "^SLURM_JOB_ID=" <<<"$env_of" && echo "${p#/proc/}"
  done
  return 0
}

cleanup() {
  local rc=$? deadline p
  trap - EXIT INT TERM
  set +e
  [ -n "${watchdog_pid:-}" ] && kill -TERM "$watchdog_pid" 2>/dev/null
  if [ "$rc" -ne 0 ]; then log_tails; fi
  if [ -n "${SLURM_CONF:-}" ] && [ -n "${slurmctld_pid:-}" ] && kill -0 "$slurmctld_pid" 2>/dev/null; then
    for j in "${jobs_submitted[@]}"; do timeout 10 scancel "$j" 2>/dev/null; done
    # Give the jobs' processes KillWait (10 s) to go before slurmd is stopped; 30 s at most.
    deadline=$(($(date +%s) + 30))
    while [ "$(date +%s)" -lt "$deadline" ]; do
      [ -z "$(timeout 10 squeue -h -o %i 2>/dev/null)" ] && [ -z "$(stepd_pids)" ] && break
      sleep 0.2
    done
  fi
  for ((i = ${#pids[@]} - 1; i >= 0; i--)); do
    stop_pid "${pids[i]%%:*}" "${pids[i]#*:}"
  done
  for p in $(stepd_pids) $(job_pids); do
    echo "cleanup: process $p ($({ cat "/proc/$p/comm"; } 2>/dev/null)) of this cluster left over: SIGKILL" >&2
    kill -KILL "$p" 2>/dev/null
  done
  wait 2>/dev/null
  if [ "${RPGPE_SLURM_TEST_KEEP:-0}" = 1 ]; then
    echo "kept $tmp"
  else
    rm -rf "$tmp"
  fi
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
# A deadline of its own, under ctest's TIMEOUT (900 s), which would SIGKILL this script and
# skip the cleanup: at RPGPE_SLURM_TEST_DEADLINE seconds (default 840) it stops itself.
(
  sleep "${RPGPE_SLURM_TEST_DEADLINE:-840}" &
  trap 'kill $!; exit 0' TERM
  wait $!
  echo "FAIL: deadline of ${RPGPE_SLURM_TEST_DEADLINE:-840} s reached: stopping" >&2
  kill -TERM $$
) &
watchdog_pid=$!

free_port() {
  /usr/bin/python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# wait_for SECONDS WHAT PID COMMAND...: polls COMMAND every 0.2 s until it succeeds; fails
# after SECONDS, or at once when process PID (the daemon that should make it succeed; 0: none)
# has exited.
wait_for() {
  local seconds=$1 what=$2 pid=$3
  shift 3
  local deadline=$(($(date +%s) + seconds))
  until "$@" >/dev/null 2>&1; do
    if [ "$pid" != 0 ] && ! kill -0 "$pid" 2>/dev/null; then
      echo "exited while waiting for $what" >&2
      return 1
    fi
    if [ "$(date +%s)" -ge "$deadline" ]; then
      echo "timed out after ${seconds}s waiting for $what" >&2
      return 1
    fi
    sleep 0.2
  done
}

t_cluster=$(now)
mkdir -p "$tmp/munge" "$tmp/munge-socket" "$tmp/state" "$tmp/spool" "$tmp/log" "$tmp/job"
chown munge:munge "$tmp/munge" "$tmp/munge-socket"
chmod 0700 "$tmp/munge"         # key, pid, seed, log
chmod 0755 "$tmp/munge-socket"  # munged requires its socket's directory to be o+x

# munged, as the munge user, with a key of its own (the system's key and socket are not used).
setpriv --reuid=munge --regid=munge --init-groups \
  mungekey --create --keyfile "$tmp/munge/munge.key" >/dev/null
setpriv --reuid=munge --regid=munge --init-groups \
  munged --foreground --key-file "$tmp/munge/munge.key" --socket "$tmp/munge-socket/munge.socket" \
  --pid-file "$tmp/munge/munged.pid" --seed-file "$tmp/munge/munged.seed" \
  --log-file "$tmp/munge/munged.log" >"$tmp/log/munged.log" 2>&1 &
pids+=("$!:munged")
if ! wait_for 20 "munged's socket" "${pids[-1]%%:*}" test -S "$tmp/munge-socket/munge.socket"; then
  cat "$tmp/munge/munged.log" "$tmp/log/munged.log" >&2 2>/dev/null
  fail "munged did not start"
fi

# slurm.conf. slurmd -C gives this machine's CPUs, sockets, cores, threads and memory. The nodes
# are this machine: the first under its own name, the others ("<name>-2", ...) as further slurmd
# daemons on it (NodeHostname = this host, each on its own port), so that the batch script's
# srun really starts one worker per node on several nodes. They share the host's address and
# CPUs: what this cannot show is a worker reaching the coordinator across a network.
ctld_port=$(free_port)
node_names=("$node")
for ((i = 2; i <= n_nodes; i++)); do node_names+=("$node-$i"); done
slurmd_ports=()
for _ in "${node_names[@]}"; do
  p=$(free_port)
  while [[ " $ctld_port ${slurmd_ports[*]} " == *" $p "* ]]; do p=$(free_port); done
  slurmd_ports+=("$p")
done
hw=$(slurmd -C | head -n 1 | sed 's/^NodeName=[^ ]* //; s/ UpTime=.*//')
cat >"$tmp/slurm.conf" <<EOF
# The cluster of deploy/slurm/slurm-test.sh (temporary).
ClusterName=rpgpetest
SlurmctldHost=$node($node_addr)
SlurmctldPort=$ctld_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$tmp/munge-socket/munge.socket
CredType=cred/munge
StateSaveLocation=$tmp/state
SlurmdSpoolDir=$tmp/spool/%n
SlurmctldPidFile=$tmp/slurmctld.pid
SlurmdPidFile=$tmp/slurmd-%n.pid
SlurmctldLogFile=$tmp/log/slurmctld.log
SlurmdLogFile=$tmp/log/slurmd-%n.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none
ReturnToService=2
MailProg=/bin/true
PlugStackConfig=$tmp/plugstack.conf
KillWait=10
MinJobAge=600
EOF
for i in "${!node_names[@]}"; do
  echo "NodeName=${node_names[i]} NodeHostname=$node NodeAddr=$node_addr Port=${slurmd_ports[i]} $hw State=UNKNOWN"
done >>"$tmp/slurm.conf"
all_nodes=$(IFS=,; echo "${node_names[*]}")
echo "PartitionName=rpgpetest Nodes=$all_nodes Default=YES MaxTime=INFINITE State=UP" >>"$tmp/slurm.conf"
: >"$tmp/plugstack.conf"
export SLURM_CONF=$tmp/slurm.conf

slurmctld -D -i -f "$SLURM_CONF" >"$tmp/log/slurmctld.out" 2>&1 &
pids+=("$!:slurmctld")
slurmctld_pid=$!
if ! wait_for 30 "slurmctld to answer (scontrol ping)" "$slurmctld_pid" sh -c 'scontrol ping | grep -q UP'; then
  fail "slurmctld did not come up"
fi
for n in "${node_names[@]}"; do
  mkdir -p "$tmp/spool/$n"
  slurmd -D -N "$n" -f "$SLURM_CONF" >"$tmp/log/slurmd-$n.out" 2>&1 &
  pids+=("$!:slurmd $n")
done
nodes_idle() { [ "$(sinfo -h -N -t idle -o %N | sort -u | wc -l)" -eq "$n_nodes" ]; }
if ! wait_for 60 "$n_nodes node(s) to be idle (sinfo)" "$slurmctld_pid" nodes_idle; then
  sinfo -N -l >&2 || true
  fail "the slurmd daemons did not register their nodes"
fi
cluster_seconds=$(elapsed "$t_cluster")
echo "cluster: $n_nodes node(s) ${node_names[*]} at $node_addr (each $hw), slurmctld port $ctld_port," \
  "slurmd ports ${slurmd_ports[*]}, up in $cluster_seconds s"
if ! out=$(timeout 60 srun -N "$n_nodes" hostname 2>&1); then
  echo "$out" >&2
  fail "srun -N $n_nodes hostname failed"
fi
echo "srun -N $n_nodes hostname:" "$(echo "$out" | xargs)"

# --- batch jobs: deploy/slurm/rpgpe.sbatch, as a user submits it ---
mkdir -p "$tmp/nodetmp"
t_jobs=$(now)

# submit NODES VAR=VALUE... -- SCRIPT_ARGS...: sbatch -N NODES the script from $tmp/job (its
# SLURM_SUBMIT_DIR) with the VAR=VALUE pairs in its environment; sets $job.
submit() {
  local export_list="ALL,RPGPE_BIN_DIR=$bin,TMPDIR=$tmp/nodetmp" n=$1
  shift
  while [ "$1" != -- ]; do
    export_list+=",$1"
    shift
  done
  shift
  job=$(cd "$tmp/job" && sbatch --parsable -N "$n" --exclusive --time=15 --export="$export_list" \
    "$src/deploy/slurm/rpgpe.sbatch" "$@") || fail "sbatch failed"
  job=${job%%;*}
  jobs_submitted+=("$job")
}
job_field() { scontrol show job -o "$job" 2>/dev/null | tr ' ' '\n' | sed -n "s/^$1=//p"; }
finished() {
  case "$(job_field JobState)" in
    COMPLETED | FAILED | CANCELLED | TIMEOUT | NODE_FAIL | OUT_OF_MEMORY | PREEMPTED | BOOT_FAIL | DEADLINE) return 0 ;;
    *) return 1 ;;
  esac
}
# wait_job SECONDS: until $job has finished; sets $state and $exit_code.
wait_job() {
  if ! wait_for "$1" "SLURM job $job to finish" "$slurmctld_pid" finished; then
    scontrol show job "$job" >&2 || true
    fail "SLURM job $job did not finish within $1 s (state $(job_field JobState))"
  fi
  state=$(job_field JobState)
  exit_code=$(job_field ExitCode)
}
show_out() {
  echo "---- $tmp/job/rpgpe-$job.out"
  grep -v '^iter ' "$tmp/job/rpgpe-$job.out" || true
  echo "---- ($(grep -c '^iter ' "$tmp/job/rpgpe-$job.out" || true) iteration lines not shown)"
}
# check_stopped: the batch script of $job stopped what it started: no process of the job is
# left (each has SLURM_JOB_ID=<job> and this cluster's SLURM_CONF in its environment), the
# coordinator and every worker logged a clean stop (SIGTERM, not SIGKILL), its node-local work
# directory (job store, key, token) is gone and the job store was copied out.
check_stopped() {
  local results=$tmp/job/rpgpe-$job left=() p env_of f
  for p in /proc/[0-9]*; do
    env_of=$({ tr '\0' '\n' <"$p/environ"; } 2>/dev/null) || continue
    grep -qx "SLURM_JOB_ID=$job" <<<"$env_of" || continue
    grep -qx "SLURM_CONF=$SLURM_CONF" <<<"$env_of" || continue
    left+=("${p#/proc/}:$({ cat "$p/comm"; } 2>/dev/null)")
  done
  [ "${#left[@]}" -eq 0 ] || fail "job $job: processes still running: ${left[*]}"
  [ ! -e "$tmp/nodetmp/rpgpe-$job" ] || fail "job $job: work directory $tmp/nodetmp/rpgpe-$job not removed"
  grep -q 'info coordinator: stopped' "$results/coordinator.log" ||
    fail "job $job: the coordinator did not log a clean stop"
  [ -s "$results/jobs.db" ] || fail "job $job: jobs.db not copied out"
  compgen -G "$results/worker-*.log" >/dev/null || fail "job $job: no worker log in $results"
  for f in "$results"/worker-*.log; do
    grep -q 'info worker: stopped' "$f" || fail "job $job: $f has no clean stop"
  done
}

# 1. A job that succeeds. The spec comes both from RPGPE_* variables and from the script's
# arguments; an argument overrides a variable (RPGPE_SAMPLES=5 loses to --samples 40), so the
# local run below gets exactly the flags the job should have been submitted with. lq (the
# paper's linear-quadratic regulator): every iteration moves the distribution (a mountain-car
# run this short stays where no episode reaches the goal and all returns are equal).
iterations=${RPGPE_SLURM_TEST_ITERATIONS:-30}
spec_env=(RPGPE_ENV=lq RPGPE_METHOD=r-pgpe-ob RPGPE_SEED=7 "RPGPE_ITERATIONS=$iterations"
          RPGPE_SAMPLES=5)
spec_args=(--samples 40 --lambda0 1e-6 --test-episodes 20 --test-interval 10)
local_flags=(--env lq --method r-pgpe-ob --seed 7 --iterations "$iterations"
             --samples 40 --lambda0 1e-6 --test-episodes 20 --test-interval 10)
t_job=$(now)
submit "$n_nodes" "${spec_env[@]}" -- "${spec_args[@]}"
echo "job 1 (succeeds): SLURM job $job: sbatch -N $n_nodes rpgpe.sbatch ${spec_args[*]} (${spec_env[*]})"
wait_job "${RPGPE_SLURM_TEST_JOB_SECONDS:-600}"
job_seconds=$(elapsed "$t_job")
echo "SLURM job $job: $state, exit code $exit_code, run time $(job_field RunTime)," \
  "sbatch to finished ${job_seconds} s"
show_out
if [ "$state" != COMPLETED ] || [ "$exit_code" != 0:0 ]; then
  fail "SLURM job $job: $state, exit code $exit_code (expected COMPLETED, 0:0)"
fi
results=$tmp/job/rpgpe-$job
for f in job-id submit-args.txt watch.txt history.jsonl history.csv result.json result.txt \
  status.json workers.json jobs.db coordinator.log ca.crt; do
  [ -s "$results/$f" ] || fail "$results/$f is missing or empty"
done
check_stopped
logs=$(cd "$results" && echo worker-*.log)
want=$(for n in "${node_names[@]}"; do echo "worker-$n.log"; done | sort | xargs)
[ "$logs" = "$want" ] || fail "job $job: worker logs '$logs', expected '$want' (one per node)"
# The coordinator listened on the first node's NodeAddr with TLS and the job's token (which a
# name that is not a loopback literal requires).
grep -Eq "listening on $node_addr:[0-9]+ \(TLS, bearer token\)" "$results/coordinator.log" ||
  fail "the coordinator did not listen on $node_addr with TLS and a token: $(grep listening "$results/coordinator.log")"

# --- the job's history and result equal `rpgpe local` with the same flags, bit for bit ---
t_local=$(now)
"$bin/rpgpe" local "${local_flags[@]}" --output json >"$tmp/local.jsonl" ||
  fail "rpgpe local ${local_flags[*]} failed"
local_seconds=$(elapsed "$t_local")
/usr/bin/python3 - "$results" "$tmp/local.jsonl" "$iterations" "$n_nodes" <<'PY' || fail "the results differ from rpgpe local (above)"
import csv, json, sys

results, local_path, iterations, nodes = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])

def lines(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]

def iteration_lines(records):
    out = []
    for r in records:
        if r.get("type") != "iteration":
            continue
        r = dict(r)
        r.pop("seconds")  # wall time: the one field that is not deterministic
        out.append(r)
    return out

errors = []
local = lines(local_path)
history = lines(results + "/history.jsonl")
remote_it, local_it = iteration_lines(history), iteration_lines(local)
if len(history) != iterations or len(remote_it) != iterations:
    errors.append(f"history.jsonl: {len(history)} lines, {len(remote_it)} iteration lines; "
                  f"expected {iterations}")
if len(local_it) != iterations:
    errors.append(f"rpgpe local: {len(local_it)} iteration lines; expected {iterations}")
for k, (a, b) in enumerate(zip(remote_it, local_it)):
    if a != b:
        diff = sorted(key for key in set(a) | set(b) if a.get(key) != b.get(key))
        errors.append(f"iteration line {k} differs in {diff}: job {a} local {b}")
        break
tests = [r["iteration"] for r in remote_it if r.get("test_return") is not None]
if tests != list(range(0, iterations, 10)):  # --test-interval 10
    errors.append(f"test iterations in the history: {tests}")

# result.json equals local's final {"type": "result"} line (eta, tau, test return).
with open(results + "/result.json") as f:
    result = json.loads(f.read())
final = local[-1]
if final.get("type") != "result":
    errors.append(f"rpgpe local's last line is not the result: {final}")
for key in ("eta", "tau", "test_return"):
    if result.get(key) != final.get(key):
        errors.append(f"result.json {key} = {result.get(key)}, rpgpe local: {final.get(key)}")

with open(results + "/history.csv", newline="") as f:
    rows = list(csv.DictReader(f))
if [int(r["iteration"]) for r in rows] != list(range(iterations)):
    errors.append(f"history.csv: iterations {[r.get('iteration') for r in rows]}")
elif [float(r["mean_return"]) for r in rows] != [r["mean_return"] for r in remote_it]:
    errors.append("history.csv mean_return differs from history.jsonl")

# One worker per node joined (the script waits for all of them) and the workers ran the
# rollouts: N per iteration and the test episodes (the coordinator runs none itself).
with open(results + "/workers.json") as f:
    workers = json.load(f)["items"]
per_worker = {w["name"]: int(w.get("rollouts_done", 0)) for w in workers}
done = sum(per_worker.values())
if len(workers) != nodes or done <= 0:
    errors.append(f"workers.json: {len(workers)} workers (expected {nodes}), {done} rollouts: "
                  f"{workers}")

with open(results + "/status.json") as f:
    status = json.load(f)
print(f"history: {len(remote_it)} iteration lines equal rpgpe local's bit for bit; "
      f"result equal; {len(workers)} worker(s), rollouts {per_worker}; status {status.get('state')}")
for e in errors:
    print("mismatch:", e, file=sys.stderr)
sys.exit(1 if errors else 0)
PY

# 2. A job whose spec the coordinator rejects: the batch job fails with `rpgpe submit`'s exit
# code (2, bad input) and still stops everything.
submit 1 RPGPE_ENV=lq -- --samples 0
echo "job 2 (bad spec --samples 0): SLURM job $job"
wait_job 300
show_out
if [ "$state" != FAILED ] || [ "$exit_code" != 2:0 ]; then
  fail "SLURM job $job: $state, exit code $exit_code (expected FAILED, 2:0)"
fi
grep -q "samples: must be in \[1, " "$tmp/job/rpgpe-$job.out" || fail "job $job: no error naming samples"
check_stopped

# 3. scancel while the job runs: the trap stops the workers and the coordinator (SIGTERM, within
# KillWait) and copies the job store out. On two nodes or more, with RPGPE_FIRST_NODE_WORKER=0:
# no worker on the coordinator's node.
if [ "$n_nodes" -ge 2 ]; then
  submit "$n_nodes" RPGPE_ENV=lq RPGPE_FIRST_NODE_WORKER=0 -- --iterations 1000000 --samples 40
  echo "job 3 (scancel while running; RPGPE_FIRST_NODE_WORKER=0): SLURM job $job"
else
  submit 1 RPGPE_ENV=lq -- --iterations 1000000 --samples 40
  echo "job 3 (scancel while running): SLURM job $job"
fi
iterating() { [ "$(grep -c '^iter ' "$tmp/job/rpgpe-$job/watch.txt" 2>/dev/null)" -ge 3 ]; }
wait_for 120 "job $job's first iterations" "$slurmctld_pid" iterating ||
  fail "job $job did not start iterating"
scancel "$job"
wait_job 120
show_out
[ "$state" = CANCELLED ] || fail "SLURM job $job: $state (expected CANCELLED)"
grep -q 'rpgpe.sbatch: stopped; exit 143' "$tmp/job/rpgpe-$job.out" ||
  fail "job $job: the batch script's trap did not run on scancel"
check_stopped
if [ "$n_nodes" -ge 2 ]; then
  logs=$(cd "$tmp/job/rpgpe-$job" && echo worker-*.log)
  want=$(for n in "${node_names[@]:1}"; do echo "worker-$n.log"; done | sort | xargs)
  [ "$logs" = "$want" ] || fail "job $job: worker logs '$logs', expected '$want' (none on $node)"
fi
# 4. A SIGTERM to the batch script alone (what --signal=B:TERM@120 sends before the time
# limit): the trap copies out the history so far while the coordinator still runs, then stops
# everything.
submit "$n_nodes" RPGPE_ENV=lq -- --iterations 1000000 --samples 40
echo "job 4 (SIGTERM to the batch script: scancel --batch --signal=TERM): SLURM job $job"
wait_for 120 "job $job's first iterations" "$slurmctld_pid" iterating ||
  fail "job $job did not start iterating"
scancel --batch --signal=TERM "$job"
wait_job 120
show_out
[ "$state" = FAILED ] || fail "SLURM job $job: $state (expected FAILED: the script exits 143)"
grep -q 'rpgpe.sbatch: stopped; exit 143' "$tmp/job/rpgpe-$job.out" ||
  fail "job $job: the batch script's trap did not run"
check_stopped
/usr/bin/python3 - "$tmp/job/rpgpe-$job" <<'PY' || fail "job $job: the history so far was not copied out"
import json, sys
with open(sys.argv[1] + "/history.jsonl") as f:
    its = [json.loads(line)["iteration"] for line in f if line.strip()]
with open(sys.argv[1] + "/status.json") as f:
    state = json.load(f)["state"]
print(f"history so far: iterations 0..{its[-1] if its else None}; job state {state}")
sys.exit(0 if len(its) >= 3 and its == list(range(len(its))) and state == "running" else 1)
PY

echo "timings: cluster start $cluster_seconds s; job 1 (sbatch to finished) $job_seconds s," \
  "rpgpe local $local_seconds s; all four jobs and the checks $(elapsed "$t_jobs") s"
echo "PASS: deploy/slurm/rpgpe.sbatch on a $n_nodes-node SLURM cluster on this machine"
