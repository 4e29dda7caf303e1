#include "server/coordinator_flags.h"

#include <CLI/CLI.hpp>

namespace rpgpe {

void AddCoordinatorFlags(CLI::App* app, CoordinatorOptions* o) {
  DispatcherOptions& dispatch = o->dispatch;
  app->add_option("--db", o->db, "SQLite job store file")->capture_default_str();
  app->add_option("--heartbeat-interval-ms", o->heartbeat_interval_ms,
                  "how often workers are told to heartbeat")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{10}, int64_t{600'000}));
  app->add_option("--heartbeat-timeout-ms", o->heartbeat_timeout_ms,
                  "drop a worker whose last heartbeat is older than this")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{20}, int64_t{3'600'000}));
  app->add_option("--batch-timeout-ms", dispatch.attempt_timeout_ms,
                  "deadline of one attempt (a chunk of a batch on one worker)")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{10}, int64_t{86'400'000}));
  app->add_option("--max-in-flight-per-worker", dispatch.max_in_flight_per_worker,
                  "attempts in flight on one worker, at most")
      ->capture_default_str()
      ->check(CLI::Range(1, 1024));
  app->add_option("--chunks-per-worker", dispatch.chunks_per_worker,
                  "chunks a batch of samples is split into, per worker, at most")
      ->capture_default_str()
      ->check(CLI::Range(1, 1024));
  app->add_option("--min-chunk-ms", dispatch.min_chunk_ms,
                  "adaptive batching: fewer, larger chunks when rollouts are cheap, keeping each "
                  "at least this long (never fewer than one per worker; 0: off)")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{0}, int64_t{600'000}));
  app->add_option("--max-attempts", dispatch.max_attempts,
                  "failed attempts of one chunk before its job fails")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000));
  app->add_flag("!--no-hedge", dispatch.hedge, "do not hedge straggling chunks");
  app->add_option("--max-running-jobs", o->jobs.max_running_jobs)
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
}

}  // namespace rpgpe
