#!/usr/bin/env bash
#SBATCH --job-name=rpgpe
#SBATCH --ntasks-per-node=1
#SBATCH --output=rpgpe-%j.out
#SBATCH --signal=B:TERM@120
#
# One rpgpe training job on a SLURM allocation: the coordinator on the first allocated node
# (where SLURM runs this batch script), one rollout worker per node (`srun`, which dials the
# coordinator), the job submitted with `rpgpe submit`, followed with `rpgpe watch` to its end,
# its history and result copied out, then every process stopped (on any exit, scancel and the
# time limit included).
#
# Usage (the arguments after the script are `rpgpe submit` job flags, see `rpgpe submit --help`;
# they override the RPGPE_* spec variables below):
#
#   sbatch -N 4 --exclusive deploy/slurm/rpgpe.sbatch \
#     --env mountain-car --method r-pgpe-ob --samples 1000 --iterations 200 --seed 1
#   sbatch -N 2 --cpus-per-task=16 --time=1:00:00 deploy/slurm/rpgpe.sbatch --spec job.json
#   RPGPE_BIN_DIR=$HOME/rpgpe/build/bin RPGPE_ENV=lq RPGPE_ITERATIONS=100 \
#     sbatch -N 1 --cpus-per-task=8 deploy/slurm/rpgpe.sbatch
#
# Scaling: add nodes (-N). Each node runs one worker with one rollout thread per CPU the job
# has there (SLURM_CPUS_ON_NODE: the node's CPUs under --exclusive, else --cpus-per-task), and
# the coordinator splits every iteration's samples over all workers; the history is the same
# bit for bit whatever the number of nodes (it equals `rpgpe local` with the same flags).
# More samples per iteration (--samples) is what more nodes speed up; a batch smaller than the
# total thread count leaves threads idle. On a large allocation, RPGPE_FIRST_NODE_WORKER=0
# leaves the coordinator's node to the coordinator.
#
# Results, in RPGPE_RESULTS_DIR (default $SLURM_SUBMIT_DIR/rpgpe-$SLURM_JOB_ID, which must be
# on a file system every node sees: the workers write their logs there and read ca.crt):
#   job-id, submit-args.txt   the rpgpe job id and the exact `rpgpe submit` arguments
#   watch.txt                 `rpgpe watch` (every iteration line, from iteration 0)
#   history.jsonl, history.csv  `rpgpe history --output json` / `--output csv`
#   result.json, result.txt   `rpgpe result`
#   status.json, workers.json `rpgpe status`, `rpgpe workers` (every worker that joined)
#   jobs.db                   the coordinator's SQLite job store (copied once it stopped)
#   coordinator.log, worker-NODE.log, ca.crt
# The batch script exits 0 exactly when the rpgpe job succeeded (`rpgpe watch`'s exit code).
# Time limit: --signal=B:TERM@120 (above) gives this script a SIGTERM 120 s before the limit; it
# then copies out the history so far and the job store (which `rpgpe resume` can continue
# from, under a coordinator started on a copy of it) and stops everything. A plain scancel
# signals every process at once: the daemons stop cleanly, the job store is copied out, the
# history files are not. (SLURM may send the signal up to a minute early: with a --time of a few
# minutes, give a smaller margin, e.g. sbatch --signal=B:TERM@30.)
#
# Environment (all optional):
#   RPGPE_BIN_DIR        directory of rpgpe, rpgpe-coordinator, rpgpe-worker (default: PATH)
#   RPGPE_ENV, RPGPE_METHOD, RPGPE_ITERATIONS, RPGPE_SEED, RPGPE_SAMPLES, RPGPE_HORIZON,
#   RPGPE_TEST_EPISODES, RPGPE_JOB_NAME, RPGPE_SPEC (a JobSpec JSON file)
#                        the job's --env, --method, --iterations, ... (unset: rpgpe's default)
#   RPGPE_RESULTS_DIR    where results go (see above)
#   RPGPE_WORK_DIR       node-local directory of the job store, the port file and the job's
#                        private key and token (default ${TMPDIR:-/tmp}/rpgpe-$SLURM_JOB_ID;
#                        removed at the end: SQLite wants a local file system)
#   RPGPE_COORDINATOR_HOST  address the coordinator binds and the workers dial (default: the
#                        first node's NodeAddr from `scontrol show node`, i.e. the address SLURM
#                        itself uses to reach that node; set it to an interconnect name or IP)
#   RPGPE_PORT           coordinator port (default 0: a free port, read from --port-file; set
#                        one when a firewall only opens a range)
#   RPGPE_SECRETS        a directory as deploy/gen-secrets.sh makes it (token, ca.crt, tls.crt,
#                        tls.key; the certificate valid for RPGPE_TLS_SERVER_NAME), that every
#                        node can read ca.crt from. Default: a CA, a certificate and a token made
#                        for this job alone (needs openssl on the first node; the key and the
#                        token stay in RPGPE_WORK_DIR, the workers get the token through srun's
#                        environment, never on a command line)
#   RPGPE_TLS_SERVER_NAME  name the workers and the CLI expect in the certificate
#                        (default rpgpe-coordinator)
#   RPGPE_INSECURE=1     plaintext without a token (--insecure): only on a network where nobody
#                        else can reach the coordinator's port; by default the coordinator,
#                        which is not on loopback, serves TLS and requires the job's token
#   RPGPE_WORKER_THREADS rollout threads per worker (default SLURM_CPUS_ON_NODE of its node;
#                        0: the CPUs the worker process may use)
#   RPGPE_FIRST_NODE_WORKER  0: no worker on the coordinator's node (needs -N 2 or more)
#   RPGPE_WORKER_WAIT    seconds to wait for the workers to join (default 120; the job starts
#                        once all have joined, or after this with those that have, if any)
#   RPGPE_WATCH_SECONDS  `rpgpe watch --max-seconds` (default 2592000, 30 days)
#   RPGPE_COORDINATOR_ARGS, RPGPE_WORKER_ARGS  extra daemon flags (word-split)
# shellcheck disable=SC2317  # (the functions the traps call are reachable)
set -euo pipefail

log() { echo "rpgpe.sbatch: $*" >&2; }
die() {
  log "error: $*"
  exit 1
}

[ -n "${SLURM_JOB_ID:-}" ] || die "not inside a SLURM job: submit with sbatch (see the header)"

# --- binaries ---
find_bin() {
  if [ -n "${RPGPE_BIN_DIR:-}" ]; then
    [ -x "$RPGPE_BIN_DIR/$1" ] || die "RPGPE_BIN_DIR=$RPGPE_BIN_DIR has no executable $1"
    echo "$RPGPE_BIN_DIR/$1"
  else
    command -v "$1" || die "$1 not found on PATH (set RPGPE_BIN_DIR to the build's bin/)"
  fi
}
rpgpe=$(find_bin rpgpe)
coordinator_bin=$(find_bin rpgpe-coordinator)
worker_bin=$(find_bin rpgpe-worker)

# --- the job's flags: RPGPE_* variables first, then the script's arguments (the last wins) ---
job_flags=()
add_flag() { if [ -n "${2:-}" ]; then job_flags+=("$1" "$2"); fi; }
add_flag --spec "${RPGPE_SPEC:-}"
add_flag --env "${RPGPE_ENV:-}"
add_flag --method "${RPGPE_METHOD:-}"
add_flag --iterations "${RPGPE_ITERATIONS:-}"
add_flag --seed "${RPGPE_SEED:-}"
add_flag --samples "${RPGPE_SAMPLES:-}"
add_flag --horizon "${RPGPE_HORIZON:-}"
add_flag --test-episodes "${RPGPE_TEST_EPISODES:-}"
add_flag --name "${RPGPE_JOB_NAME:-slurm-$SLURM_JOB_ID}"
job_flags+=("$@")

# --- directories ---
results=${RPGPE_RESULTS_DIR:-${SLURM_SUBMIT_DIR:-$PWD}/rpgpe-$SLURM_JOB_ID}
mkdir -p "$results"
chmod 0755 "$results"
results=$(cd "$results" && pwd)
work=${RPGPE_WORK_DIR:-${TMPDIR:-/tmp}/rpgpe-$SLURM_JOB_ID}
mkdir -p "$work"
chmod 0700 "$work"  # the job store, the private key and the token
printf '%q ' "${job_flags[@]}" >"$results/submit-args.txt"
echo >>"$results/submit-args.txt"

mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
first=${SLURMD_NODENAME:-${nodes[0]}}
host=${RPGPE_COORDINATOR_HOST:-}
if [ -z "$host" ]; then
  host=$(scontrol show node -o "$first" 2>/dev/null | tr ' ' '\n' | sed -n 's/^NodeAddr=//p')
  host=${host:-$(hostname)}
fi
port=${RPGPE_PORT:-0}
server_name=${RPGPE_TLS_SERVER_NAME:-rpgpe-coordinator}
log "job $SLURM_JOB_ID: nodes ${nodes[*]}; coordinator on $first, listening on $host:$port;" \
  "results in $results"

# --- transport security ---
# The coordinator listens on a non-loopback address, where the daemons require TLS (and refuse a
# token without it) unless --insecure is given (transport/transport.cc, CheckListenAddress).
coordinator_tls=()
client_tls=()
if [ "${RPGPE_INSECURE:-0}" = 1 ]; then
  log "RPGPE_INSECURE=1: plaintext, no token (--insecure)"
  coordinator_tls=(--insecure)
  unset RPGPE_AUTH_TOKEN
else
  if [ -n "${RPGPE_SECRETS:-}" ]; then
    for f in token ca.crt tls.crt tls.key; do
      [ -r "$RPGPE_SECRETS/$f" ] || die "RPGPE_SECRETS=$RPGPE_SECRETS has no readable $f"
    done
    ca=$RPGPE_SECRETS/ca.crt cert=$RPGPE_SECRETS/tls.crt key=$RPGPE_SECRETS/tls.key
    token_file=$RPGPE_SECRETS/token
  else
    # A CA, a certificate and a token for this job alone. The CA's key is deleted once it has
    # signed; the certificate and the token are worth nothing after the job.
    command -v openssl >/dev/null || die "openssl not found: set RPGPE_SECRETS or RPGPE_INSECURE=1"
    ca=$results/ca.crt cert=$work/tls.crt key=$work/tls.key token_file=$work/token
    (umask 077 && openssl rand -hex 32 >"$token_file")
    (umask 077 && openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
      -days 30 -keyout "$work/ca.key" -out "$ca" -subj "/CN=rpgpe CA for SLURM job $SLURM_JOB_ID" \
      -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign" \
      2>/dev/null)
    chmod 0644 "$ca"  # public: the workers on every node read it
    san="DNS:$server_name"
    if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then san+=",IP:$host"; else san+=",DNS:$host"; fi
    (umask 077 && openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
      -keyout "$key" -out "$work/tls.csr" -subj "/CN=rpgpe-coordinator" 2>/dev/null)
    printf '%s\n' "subjectAltName=$san" "extendedKeyUsage=serverAuth,clientAuth" \
      "keyUsage=critical,digitalSignature" "basicConstraints=critical,CA:FALSE" >"$work/tls.ext"
    openssl x509 -req -in "$work/tls.csr" -CA "$ca" -CAkey "$work/ca.key" -days 30 \
      -set_serial "0x$(openssl rand -hex 16)" -extfile "$work/tls.ext" -out "$cert" 2>/dev/null
    rm -f "$work/ca.key" "$work/tls.csr" "$work/tls.ext"
  fi
  coordinator_tls=(--tls-cert "$cert" --tls-key "$key" --auth-token-file "$token_file")
  client_tls=(--tls-ca "$ca" --tls-server-name "$server_name")
  # The workers (through srun's environment) and the CLI read the token from here; it never
  # appears on a command line.
  RPGPE_AUTH_TOKEN=$(cat "$token_file")
  export RPGPE_AUTH_TOKEN
fi

# --- cleanup, on every exit ---
coordinator_pid=""
srun_pid=""
watch_pid=""
stop() {  # PID NAME SECONDS: SIGTERM, then SIGKILL after SECONDS
  local pid=$1 name=$2 seconds=$3
  [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null || return 0
  kill -TERM "$pid" 2>/dev/null || true
  for _ in $(seq 1 $((seconds * 10))); do
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  if kill -0 "$pid" 2>/dev/null; then
    log "$name (pid $pid) still running ${seconds}s after SIGTERM: SIGKILL"
    kill -KILL "$pid" 2>/dev/null || true
  fi
  wait "$pid" 2>/dev/null || true
}
stop_workers() {
  [ -n "$srun_pid" ] && kill -0 "$srun_pid" 2>/dev/null || return 0
  # SIGTERM to the workers themselves (they finish the chunks in flight and exit 0), through
  # `scancel --signal` on their step: srun, given a SIGTERM, would cancel the step instead
  # (SIGKILL after KillWait). Then srun ends with its tasks.
  local step
  step=$(squeue -h -s -j "$SLURM_JOB_ID" -o '%i %j' 2>/dev/null |
    awk '$2 == "rpgpe-workers" { print $1; exit }')
  if [ -n "$step" ]; then
    scancel --signal=TERM "$step" 2>/dev/null
    for _ in $(seq 1 200); do
      kill -0 "$srun_pid" 2>/dev/null || break
      sleep 0.1
    done
  fi
  stop "$srun_pid" "srun (workers)" 10
}
id=""
copied=0
copy_out() {  # FILE COMMAND...: rpgpe COMMAND ... > results/FILE
  local file=$1
  shift
  "$rpgpe" "$@" "${client_tls[@]}" >"$results/$file" || log "warning: rpgpe $* failed"
}
copy_results() {  # what the coordinator has of job $id, finished or not
  copied=1
  copy_out history.jsonl history "$id" --output json --timeout 600
  copy_out history.csv history "$id" --output csv --timeout 600
  copy_out status.json status "$id" --output json
  copy_out workers.json workers --output json
}
cleanup() {
  local rc=$?
  trap - EXIT INT TERM
  set +e
  # Stopped early (a SIGTERM to this script alone: sbatch --signal=B:TERM@SECONDS before the
  # time limit, or scancel --batch --signal=TERM): copy out the history so far while the
  # coordinator still runs. (A plain scancel signals the coordinator too; then this fails.)
  if [ -n "$id" ] && [ "$copied" = 0 ]; then
    if "$rpgpe" status "$id" "${client_tls[@]}" >/dev/null 2>&1; then
      copy_results
    else
      log "the coordinator no longer answers (signalled too): history not copied; jobs.db is"
    fi
  fi
  # The watch first (it would ride out the coordinator's stop, reconnecting for
  # --reconnect-seconds), then the workers, then the coordinator (it commits the job store
  # before it exits).
  stop "$watch_pid" "rpgpe watch" 5
  stop_workers
  stop "$coordinator_pid" rpgpe-coordinator 20
  [ -f "$work/jobs.db" ] && cp "$work/jobs.db" "$results/jobs.db"
  if [ -z "${RPGPE_SECRETS:-}" ]; then rm -f "$work/token" "$work/tls.key" "$work/tls.crt"; fi
  if [ -z "${RPGPE_WORK_DIR:-}" ]; then rm -rf "$work"; fi
  log "stopped; exit $rc; results in $results"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 143' TERM
trap 'exit 130' INT

wait_until() {  # SECONDS PID COMMAND...: COMMAND succeeds; fails after SECONDS or if PID exits
  local deadline=$(($(date +%s) + $1)) pid=$2
  shift 2
  until "$@" >/dev/null 2>&1; do
    kill -0 "$pid" 2>/dev/null || return 1
    [ "$(date +%s)" -lt "$deadline" ] || return 1
    sleep 0.2
  done
}

# --- coordinator, on this (the first) node ---
# shellcheck disable=SC2086  # RPGPE_COORDINATOR_ARGS is word-split on purpose
"$coordinator_bin" --listen "$host:$port" --port-file "$work/coordinator.port" \
  --db "$work/jobs.db" "${coordinator_tls[@]}" ${RPGPE_COORDINATOR_ARGS:-} \
  >"$results/coordinator.log" 2>&1 </dev/null &
coordinator_pid=$!
if ! wait_until 60 "$coordinator_pid" test -s "$work/coordinator.port"; then
  tail -n 30 "$results/coordinator.log" >&2
  die "the coordinator did not start serving within 60 s (log above: $results/coordinator.log)"
fi
port=$(cat "$work/coordinator.port")
export RPGPE_COORDINATOR=$host:$port
log "coordinator (pid $coordinator_pid) serving on $RPGPE_COORDINATOR"

# --- workers: one per node, through srun ---
worker_nodes=("${nodes[@]}")
srun_nodes=()
if [ "${RPGPE_FIRST_NODE_WORKER:-1}" = 0 ]; then
  [ "${#nodes[@]}" -ge 2 ] || die "RPGPE_FIRST_NODE_WORKER=0 needs at least 2 nodes"
  worker_nodes=("${nodes[@]:1}")
  srun_nodes=(--exclude="$first")
fi
n_workers=${#worker_nodes[@]}
# --whole: the step gets all of the job's CPUs on each node (not one per task); the batch
# step that runs this script does not count against it. Each task, on its node, logs to
# worker-<node>.log, names the worker <node>-<pid> and sets --threads from that node's
# SLURM_CPUS_ON_NODE (flags in RPGPE_WORKER_ARGS come after, and win).
# shellcheck disable=SC2016,SC2086  # $SLURMD_NODENAME...: the task's; RPGPE_WORKER_ARGS: split
srun --nodes="$n_workers" --ntasks="$n_workers" --ntasks-per-node=1 --whole \
  --kill-on-bad-exit=0 "${srun_nodes[@]}" --job-name=rpgpe-workers --input=none \
  bash -c 'exec >"$0/worker-$SLURMD_NODENAME.log" 2>&1
           exec "$1" --name "$SLURMD_NODENAME-$$" \
             --threads "${RPGPE_WORKER_THREADS:-${SLURM_CPUS_ON_NODE:-0}}" "${@:2}"' \
  "$results" "$worker_bin" --coordinator "$RPGPE_COORDINATOR" "${client_tls[@]}" \
  ${RPGPE_WORKER_ARGS:-} &
srun_pid=$!

joined() {  # how many workers the coordinator has
  "$rpgpe" workers --output json "${client_tls[@]}" 2>/dev/null | grep -o '"rollouts_done"' | wc -l
}
deadline=$(($(date +%s) + ${RPGPE_WORKER_WAIT:-120}))
while [ "$(joined)" -lt "$n_workers" ] && [ "$(date +%s)" -lt "$deadline" ]; do
  kill -0 "$srun_pid" 2>/dev/null || break
  kill -0 "$coordinator_pid" 2>/dev/null || die "the coordinator exited (see $results/coordinator.log)"
  sleep 0.5
done
n_joined=$(joined)
[ "$n_joined" -ge 1 ] || die "no worker joined (see $results/worker-*.log)"
[ "$n_joined" -ge "$n_workers" ] || log "warning: only $n_joined of $n_workers workers joined"
log "$n_joined worker(s) joined"

# --- the job ---
id=$("$rpgpe" submit "${client_tls[@]}" "${job_flags[@]}")
echo "$id" >"$results/job-id"
log "submitted $id: rpgpe submit $(cat "$results/submit-args.txt")"
# In the background, so that a SIGTERM (scancel, the time limit) runs the trap at once.
"$rpgpe" watch "$id" --from 0 --max-seconds "${RPGPE_WATCH_SECONDS:-2592000}" "${client_tls[@]}" \
  >"$results/watch.txt" 2>&1 &
watch_pid=$!
watch_rc=0
wait "$watch_pid" || watch_rc=$?
cat "$results/watch.txt"

# --- results ---
copy_results
if [ "$watch_rc" -eq 0 ]; then
  copy_out result.json result "$id" --output json
  copy_out result.txt result "$id"
  log "job $id succeeded"
else
  log "job $id did not succeed (rpgpe watch exit $watch_rc; see $results/status.json)"
fi
exit "$watch_rc"
