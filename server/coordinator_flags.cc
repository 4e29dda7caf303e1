#include "server/coordinator_flags.h"

#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <cmath>
#include <map>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "daemon/machine.h"

namespace rpgpe {
absl::StatusOr<int64_t> ParseByteSize(const std::string& flag, const std::string& text) {
  std::string t = absl::AsciiStrToLower(absl::StripAsciiWhitespace(text));
  if (t.empty()) return 0;
  if (t == "none") return -1;
  double scale = 1;
  const std::string units = "kmgt";
  if (!t.empty() && t.back() == 'b') t.pop_back();
  if (!t.empty() && t.back() == 'i') t.pop_back();
  if (!t.empty() && units.find(t.back()) != std::string::npos) {
    scale = std::pow(1024.0, static_cast<double>(units.find(t.back()) + 1));
    t.pop_back();
  }
  double value = 0;
  if (!absl::SimpleAtod(t, &value) || !std::isfinite(value) || value <= 0 || value * scale > 9e18) {
    return absl::InvalidArgumentError(
        absl::StrCat(flag, ": must be a size such as 512M, 8G or 1.5T (or none), got '",
                     text.substr(0, 64), "'"));
  }
  return static_cast<int64_t>(value * scale);
}

absl::Status FinishCoordinatorOptions(const DaemonOptions& daemon, CoordinatorOptions* o) {
  o->max_message_bytes = daemon.max_message_mb << 20;
  JobLimits& limits = o->jobs.limits;
  const int64_t job = limits.max_job_bytes;      // 0: default, -1: none
  const int64_t total = limits.max_total_bytes;  // 0: default, -1: none
  const JobLimits defaults =
      DefaultJobLimits(ReadMachineLimits().memory_bytes(), o->max_message_bytes);
  limits.max_message_bytes = o->max_message_bytes;
  limits.max_total_bytes = total == 0 ? defaults.max_total_bytes : std::max<int64_t>(0, total);
  limits.max_job_bytes = job == 0 ? limits.max_total_bytes : std::max<int64_t>(0, job);
  if (o->jobs.estimator_threads == 0) o->jobs.estimator_threads = ReadMachineLimits().cpus();
  return o->Validate();
}

namespace {

// Adds `name` bound to *value, its default shown in --help, accepting
// CLI::Range(min, max) (the range's type as given, which the help names).
template <typename T, typename R>
void AddBoundedOption(CLI::App* app, const char* name, T* value, R min, R max,
                      const char* help = "") {
  app->add_option(name, *value, help)->capture_default_str()->check(CLI::Range(min, max));
}

// --db and the workers' heartbeat timing.
void AddStoreAndHeartbeatFlags(CLI::App* app, CoordinatorOptions* o) {
  app->add_option("--db", o->db, "SQLite job store file")->capture_default_str();
  AddBoundedOption(app, "--heartbeat-interval-ms", &o->heartbeat_interval_ms, int64_t{10},
                   int64_t{600'000}, "how often workers are told to heartbeat");
  AddBoundedOption(app, "--heartbeat-timeout-ms", &o->heartbeat_timeout_ms, int64_t{20},
                   int64_t{3'600'000}, "drop a worker whose last heartbeat is older than this");
}

// How batches are cut into chunks, sent, retried and hedged.
void AddDispatchFlags(CLI::App* app, DispatcherOptions* d) {
  AddBoundedOption(app, "--deadline-slack-ms", &d->deadline_slack_ms, int64_t{10},
                   int64_t{86'400'000},
                   "the deadline of one attempt (a chunk on one worker) is this plus the job's "
                   "rollout budget (rollout_budget_ms) times its rounds of rollouts on the "
                   "worker (default 10000)");
  // The deadline derives from each job's rollout budget now; the old flag
  // is refused with a pointer to what replaced it, not silently ignored.
  app->add_option_function<std::string>(
         "--batch-timeout-ms",
         [](const std::string&) {
           throw CLI::ValidationError(
               "--batch-timeout-ms",
               "replaced: an attempt's deadline derives from the job's rollout budget "
               "(submit --rollout-budget-ms) plus --deadline-slack-ms (docs/reliability.md)");
         },
         "replaced by the job's --rollout-budget-ms and --deadline-slack-ms")
      ->group("");
  AddBoundedOption(app, "--max-in-flight-per-worker", &d->max_in_flight_per_worker, 1, 1024,
                   "attempts in flight on one worker, at most");
  AddBoundedOption(app, "--chunks-per-worker", &d->chunks_per_worker, 1, 1024,
                   "chunks a batch of samples is split into, per worker, at most");
  AddBoundedOption(app, "--min-chunk-ms", &d->min_chunk_ms, int64_t{0}, int64_t{600'000},
                   "adaptive batching: fewer, larger chunks when rollouts are cheap, keeping each "
                   "at least this long (but see --min-chunks and --chunk-cost-us; 0: off)");
  AddBoundedOption(app, "--min-chunks", &d->min_chunks, 1, 4096,
                   "adaptive batching: the fewest chunks a cheap batch is cut into (or one per "
                   "worker, when fewer)");
  AddBoundedOption(app, "--chunk-cost-us", &d->chunk_cost_us, int64_t{0}, int64_t{1'000'000},
                   "adaptive batching: what one chunk costs the coordinator; a batch spreads over "
                   "at least sqrt(its work / this) workers (0: no such floor)");
  AddBoundedOption(app, "--max-attempts", &d->max_attempts, 1, 1000,
                   "failed attempts of one chunk before its job fails");
  app->add_flag("!--no-hedge", d->hedge, "do not hedge straggling chunks");
}

// How many jobs run, on how many threads, and how often they commit.
void AddJobFlags(CLI::App* app, JobManagerOptions* jobs) {
  AddBoundedOption(app, "--max-running-jobs", &jobs->max_running_jobs, 1, 100000);
  AddBoundedOption(app, "--trainer-threads", &jobs->trainer_threads, 1, 4096,
                   "threads that run the iterations of all running jobs (round robin, one "
                   "iteration at a time; a job holds one only while an iteration is in flight)");
  jobs->estimator_threads = 0;
  AddBoundedOption(app, "--estimator-threads", &jobs->estimator_threads, 0, 4096,
                   "threads that compute the estimator's gradient (column chunks of every job's "
                   "iterations; records do not depend on the number); 0: the CPUs this process "
                   "may use (affinity mask and cgroup CPU quota)");
  AddBoundedOption(app, "--commit-interval-ms", &jobs->commit_interval_ms, 0, 60'000,
                   "group commit: iterations are published at once and committed to --db, all "
                   "jobs in one transaction, at this interval (a crash loses nothing: the "
                   "coordinator recomputes uncommitted iterations bit for bit); 0: strict, "
                   "each iteration committed before it is published");
}

// Whom the coordinator stops trusting: quarantine, and redundant verification.
void AddTrustFlags(CLI::App* app, CoordinatorOptions* o) {
  AddBoundedOption(app, "--quarantine-after", &o->quarantine_after, 1, 1000,
                   "consecutive failed chunks that quarantine a worker (its identity)");
  AddBoundedOption(app, "--quarantine-ms", &o->quarantine_ms, int64_t{1},
                   int64_t{30LL * 86'400'000},
                   "how long a quarantine lasts (`rpgpe workers --release` ends it sooner)");
  AddBoundedOption(app, "--probation-chunks", &o->probation_chunks, 0, 1000,
                   "chunks of a new worker identity verified on another worker (one in good "
                   "standing when there is one) before it gets unverified work; 0: none");
  AddBoundedOption(app, "--verify-fraction", &o->dispatch.verify_fraction, 0.0, 1.0,
                   "fraction of chunks also run on a second worker and compared bit for bit "
                   "(a third decides a mismatch; the worker in the minority is quarantined)");
}

// --max-job-memory and --max-total-memory, as text (FinishCoordinatorOptions
// turns them into bytes).
void AddMemoryFlags(CLI::App* app, JobLimits* limits) {
  // Sizes are parsed as they are given; FinishCoordinatorOptions fills in
  // the defaults (0 here) and "none" (-1 here).
  const auto size_flag = [app](const char* name, int64_t* out, const char* help) {
    app->add_option_function<std::string>(
           name,
           [name, out](const std::string& text) {
             absl::StatusOr<int64_t> bytes = ParseByteSize(name, text);
             if (!bytes.ok()) throw CLI::ValidationError(std::string(bytes.status().message()));
             *out = *bytes;
           },
           help)
        ->type_name("SIZE");
  };
  size_flag("--max-job-memory", &limits->max_job_bytes,
            "coordinator memory one job may need, e.g. 8G (default: --max-total-memory)");
  size_flag("--max-total-memory", &limits->max_total_bytes,
            "coordinator memory all running jobs may need together, e.g. 16G, or none "
            "(default: 75% of this machine's memory or of the container's memory limit)");
}

}  // namespace

void AddCoordinatorFlags(CLI::App* app, CoordinatorOptions* o) {
  AddStoreAndHeartbeatFlags(app, o);
  AddDispatchFlags(app, &o->dispatch);
  AddJobFlags(app, &o->jobs);
  AddTrustFlags(app, o);
  AddMemoryFlags(app, &o->jobs.limits);
}

}  // namespace rpgpe
