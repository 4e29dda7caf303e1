#!/usr/bin/env bash
# The main job on one machine: a coordinator and two workers on loopback,
# the paper's mountain-car job (R-PGPE_OB, N = 10, T = 40, 50 iterations)
# submitted and watched to the end, its result printed, the daemons stopped.
#   deploy/local-cluster.sh [BUILD_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-build}/bin
work=$(mktemp -d /tmp/rpgpe-cluster.XXXXXX)
pids=()
cleanup() {
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
}
trap cleanup EXIT

wait_port() {
  for _ in $(seq 1 200); do
    if [ -s "$1" ]; then cat "$1"; return 0; fi
    sleep 0.05
  done
  echo "timed out waiting for $1" >&2
  return 1
}

"$bin/rpgpe-coordinator" --listen 127.0.0.1:0 --db "$work/jobs.db" \
  --port-file "$work/coordinator.port" >"$work/coordinator.log" 2>&1 &
pids+=($!)
port=$(wait_port "$work/coordinator.port")
export RPGPE_COORDINATOR=127.0.0.1:$port
echo "coordinator on $RPGPE_COORDINATOR (logs in $work)"
# Workers dial the coordinator and listen on nothing.
for i in 1 2; do
  "$bin/rpgpe-worker" --coordinator "$RPGPE_COORDINATOR" --threads 1 --name "worker-$i" \
    >"$work/worker-$i.log" 2>&1 &
  pids+=($!)
done
for _ in $(seq 1 100); do
  [ "$("$bin/rpgpe" workers --output json | grep -o '"rollouts_done"' | wc -l)" -ge 2 ] && break
  sleep 0.05
done
"$bin/rpgpe" workers

id=$("$bin/rpgpe" submit --env mountain-car --method r-pgpe-ob --samples 10 --horizon 40 \
  --iterations 50 --lambda0 1e-6 --seed 1 --test-episodes 100 --name paper-mountain-car)
echo "submitted job $id"
"$bin/rpgpe" watch "$id"
"$bin/rpgpe" result "$id"
