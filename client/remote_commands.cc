#include "client/remote_commands.h"

#include <algorithm>
#include <chrono>
#include <deque>
#include <iostream>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/command.h"
#include "client/coordinator_client.h"
#include "client/job_flags.h"
#include "client/output.h"
#include "client/remote_flags.h"
#include "client/tensorboard_history.h"
#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "common/names.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {
namespace {

const std::vector<OutputFormat> kTextJsonCsv = {OutputFormat::kText, OutputFormat::kJson,
                                                OutputFormat::kCsv};

std::string Summary(const Eigen::VectorXd& v) {
  std::string out = "[";
  const Eigen::Index shown = std::min<Eigen::Index>(v.size(), 6);
  for (Eigen::Index i = 0; i < shown; ++i) {
    absl::StrAppend(&out, i ? ", " : "", absl::StrFormat("%.4g", v[i]));
  }
  if (v.size() > shown) absl::StrAppend(&out, ", ... (", v.size(), " in all)");
  return out + "]";
}

// ------------------------------------------------------------------ submit

struct SubmitOptions {
  explicit SubmitOptions(CLI::App* app) : remote(app), job(app) {}
  RemoteFlags remote;
  JobFlags job;
};

int RunSubmit(const SubmitOptions& options) {
  absl::StatusOr<v1::JobSpec> spec = options.job.ToProto();
  if (!spec.ok()) return ReportError(spec.status(), kExitUsage);
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<std::string> id = client.Submit(JobRequestFromProto(*spec));
    if (!id.ok()) return FailCall(id.status());
    std::cout << (format == OutputFormat::kJson ? nlohmann::json{{"id", *id}}.dump() : *id)
              << std::endl;
    return kExitOk;
  });
}

// ------------------------------------------------------------------ job-id commands

struct JobIdOptions {
  explicit JobIdOptions(CLI::App* app, std::vector<OutputFormat> formats = TextOrJson())
      : remote(app, std::move(formats)) {
    app->add_option("id", id, "job id (from `rpgpe submit` or `rpgpe list`)")->required();
  }
  RemoteFlags remote;
  std::string id;
};

void PrintStatusText(const Job& job) {
  std::cout << "job " << job.id << (job.name.empty() ? "" : " (" + job.name + ")") << ": "
            << JobStateName(job.state) << ", iteration " << job.iteration << "/"
            << job.spec.iterations << "\n";
  std::cout << "  " << job.spec.problem.env.name << " " << MethodName(job.spec.method)
            << " N=" << job.spec.samples << " T=" << job.spec.problem.horizon
            << " seed=" << job.spec.problem.seed << "\n";
  // The field's configuration (issue 17), only when used, so the status of
  // the paper's configurations reads as before.
  const StepRule& step = job.spec.step;
  if (step.kind == StepKind::kClipUp) {
    std::cout << "  step clipup: step size " << absl::StrFormat("%g", step.learning_rate)
              << ", momentum " << absl::StrFormat("%g", step.momentum) << ", max speed "
              << absl::StrFormat("%g", step.max_speed) << ", tau learning rate "
              << absl::StrFormat("%g", step.tau_learning_rate) << ", tau max change "
              << absl::StrFormat("%g", step.tau_max_change) << "\n";
  }
  if (job.spec.fitness_shaping != FitnessShaping::kNone) {
    std::cout << "  fitness shaping " << FitnessShapingName(job.spec.fitness_shaping) << "\n";
  }
  if (!job.forked_from.empty()) {
    std::cout << "  forked from " << job.forked_from << " at iteration " << job.first_iteration
              << "\n";
  }
  if (job.latest.has_value()) std::cout << "  latest: " << FormatIterationText(*job.latest) << "\n";
  if (job.dist.dim() > 0) {
    std::cout << "  lambda " << absl::StrFormat("%.1e", job.lambda) << "\n";
    std::cout << "  eta = " << Summary(job.dist.eta) << "\n";
    std::cout << "  tau = " << Summary(job.dist.tau) << "\n";
  }
  if (job.result.has_value()) {
    std::cout << "  test return " << absl::StrFormat("%.6g", job.result->test_return) << "\n";
  }
  if (!job.reason.empty()) std::cout << "  " << job.reason << "\n";
  if (!job.error.empty()) std::cout << "  error: " << job.error << "\n";
  std::cout << std::flush;
}

int RunStatus(const JobIdOptions& options) {
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<Job> job = client.GetJob(options.id);
    if (!job.ok()) return FailCall(job.status());
    if (format == OutputFormat::kJson) {
      std::cout << JobToJson(*job).dump() << std::endl;
    } else {
      PrintStatusText(*job);
    }
    return kExitOk;
  });
}

struct WatchOptions {
  explicit WatchOptions(CLI::App* app) : job(app) {
    app->add_option("--reconnect-seconds", reconnect_seconds,
                    "keep retrying this long when the coordinator goes away (default 30)")
        ->check(CLI::Range(0.0, 86400.0));
    app->add_option("--max-seconds", max_seconds,
                    "give up watching after this long (default 86400)")
        ->check(CLI::Range(0.001, 31.0 * 86400.0));
    CLI::Option* from = app->add_option(
        "--from", from_iteration,
        "replay the records from this iteration on (0: the whole history); by default the "
        "watch starts at the latest record");
    from->check(CLI::Range(int64_t{0}, std::numeric_limits<int64_t>::max()));
    app->add_option("--tail", tail, "start with the last K records (default 1)")
        ->check(CLI::Range(int64_t{0}, std::numeric_limits<int64_t>::max()))
        ->excludes(from);
  }
  JobIdOptions job;
  double reconnect_seconds = 30;
  double max_seconds = 86400;
  std::optional<int64_t> from_iteration;
  std::optional<int64_t> tail;
};

std::string StatusHelp() {
  return absl::StrCat(
      "`rpgpe status` prints the job's state, iteration i/K, the spec's environment, method, N, "
      "horizon T and seed, the latest iteration's line (columns below), the current lambda and "
      "the distribution (eta, tau: the first 6 entries) the next iteration samples from, the "
      "final test return once succeeded, and why it waits or failed.\n",
      kIterationColumnsHelp);
}

std::string WatchHelp() {
  return absl::StrCat(
      "Each iteration line (columns below) is followed by [done/K] and the progress:\n"
      "  elapsed     since the job was submitted (the coordinator's clock against this one's)\n"
      "  it/s        iterations per second, rollouts/s the training and test rollouts per\n"
      "              second, both over the last (up to 20) iterations that finished while\n"
      "              watching, from their arrival times ('-' until two have arrived)\n"
      "  ETA         the iterations left at that rate (the final test episodes not counted)\n"
      "By default the watch starts at the latest iteration; --from 0 replays the whole\n"
      "history, --tail K the last K records. --output json prints the iteration lines of\n"
      "`rpgpe history` and {\"type\": \"state\", ...} lines (then the {\"type\": \"result\"}\n"
      "line when the job succeeded), without the progress (docs/cli-output.md).\n",
      kIterationColumnsHelp);
}

// "42s", "3m07s", "2h05m".
std::string FormatDuration(double seconds) {
  if (!(seconds >= 0)) seconds = 0;
  const int64_t s = static_cast<int64_t>(seconds + 0.5);
  if (s < 60) return absl::StrFormat("%ds", s);
  if (s < 3600) return absl::StrFormat("%dm%02ds", s / 60, s % 60);
  return absl::StrFormat("%dh%02dm", s / 3600, (s / 60) % 60);
}

// The progress of `rpgpe watch`: rates from the arrival times of the
// iterations that finished while watching (replayed records, those done
// before the watch started, arrive at once and are not counted).
class WatchProgress {
 public:
  // The job as the first event carries it.
  void Start(const Job& job) {
    started_ = true;
    first_live_ = job.iteration;
    created_unix_ms_ = job.created_unix_ms;
    samples_ = job.spec.samples;
    test_episodes_ = job.spec.test_episodes;
  }
  bool started() const { return started_; }

  // Records an arrival; returns "  elapsed ...  it/s ...  rollouts/s ...  ETA ...".
  std::string Arrived(const IterationRecord& record, int64_t iterations) {
    const auto now = std::chrono::steady_clock::now();
    if (record.iteration >= first_live_) {
      const int64_t rollouts = samples_ + (record.test_return.has_value() ? test_episodes_ : 0);
      window_.push_back({now, rollouts});
      if (window_.size() > kWindow) window_.pop_front();
    }
    std::string out = absl::StrCat(
        "  elapsed ",
        FormatDuration(static_cast<double>(absl::ToUnixMillis(absl::Now()) - created_unix_ms_) /
                       1000.0));
    const double span =
        window_.size() >= 2
            ? std::chrono::duration<double>(window_.back().time - window_.front().time).count()
            : 0.0;
    if (span <= 0) return absl::StrCat(out, "  it/s -  rollouts/s -  ETA -");
    int64_t rollouts = 0;
    for (size_t i = 1; i < window_.size(); ++i) rollouts += window_[i].rollouts;
    const double per_second = static_cast<double>(window_.size() - 1) / span;
    const int64_t left = std::max<int64_t>(0, iterations - (record.iteration + 1));
    return absl::StrCat(out,
                        absl::StrFormat("  it/s %.3g  rollouts/s %.0f  ETA ", per_second,
                                        static_cast<double>(rollouts) / span),
                        FormatDuration(static_cast<double>(left) / per_second));
  }

 private:
  static constexpr size_t kWindow = 20;
  struct Arrival {
    std::chrono::steady_clock::time_point time;
    int64_t rollouts;
  };
  bool started_ = false;
  int64_t first_live_ = 0;
  int64_t created_unix_ms_ = 0;
  int64_t samples_ = 0;
  int64_t test_episodes_ = 0;
  std::deque<Arrival> window_;
};

int RunWatch(const WatchOptions& options) {
  const std::string& id = options.job.id;
  return WithClient(options.job.remote, [&](CoordinatorClient& client, OutputFormat format) {
    // The first call starts where the user asked (by default the latest
    // record); a reconnection resumes after the last record shown.
    int64_t next = options.from_iteration.value_or(0);
    std::optional<int64_t> tail;
    if (!options.from_iteration.has_value()) tail = options.tail.value_or(1);
    std::optional<JobState> state;
    std::string error;
    std::optional<int64_t> iterations;  // of the spec: whole-job events carry it
    WatchProgress progress;
    auto unavailable_since = std::chrono::steady_clock::time_point::max();
    while (true) {
      absl::Status status =
          client.Watch(id, next, tail, options.max_seconds, [&](const JobEvent& event) {
            unavailable_since = std::chrono::steady_clock::time_point::max();
            tail.reset();
            error = event.job.error;
            if (!event.job_is_summary) {
              iterations = event.job.spec.iterations;
              if (!progress.started()) progress.Start(event.job);
            }
            if (event.record.has_value()) {
              next = event.record->iteration + 1;
              if (format == OutputFormat::kJson) {
                std::cout << RecordToJson(*event.record, /*include_timing=*/true).dump()
                          << std::endl;
              } else {
                const int64_t total = iterations.value_or(0);
                std::cout << FormatIterationText(*event.record)
                          << absl::StrFormat("  [%d/%d]", next, total)
                          << progress.Arrived(*event.record, total) << std::endl;
              }
            } else if (event.state.has_value()) {
              state = event.state;
              if (format == OutputFormat::kJson) {
                std::cout << StateEventToJson(event, iterations).dump() << std::endl;
                if (*state == JobState::kSucceeded && event.job.result.has_value()) {
                  // A state change carries the whole job (spec included).
                  std::cout
                      << ResultToJson(*event.job.result, event.job.spec.test_episodes > 0).dump()
                      << std::endl;
                }
              } else {
                std::cout << "job " << id << ": " << JobStateName(*state) << std::endl;
                if (*state == JobState::kSucceeded && event.job.result.has_value()) {
                  std::cout << "test return "
                            << absl::StrFormat("%.6g", event.job.result->test_return) << std::endl;
                }
              }
            }
            return true;
          });
      if (status.ok() || (state.has_value() && IsFinal(*state))) break;
      if (status.code() == absl::StatusCode::kUnavailable) {
        // The coordinator went away (restart?): resume from the next record.
        const auto now = std::chrono::steady_clock::now();
        if (unavailable_since == std::chrono::steady_clock::time_point::max()) {
          unavailable_since = now;
          std::cerr << "coordinator unavailable; reconnecting..." << std::endl;
        }
        if (now - unavailable_since < std::chrono::duration<double>(options.reconnect_seconds)) {
          std::this_thread::sleep_for(std::chrono::milliseconds(250));
          continue;
        }
      }
      return FailCall(status);
    }
    if (state == JobState::kFailed && !error.empty()) {
      std::cerr << "job " << id << " failed: " << error << std::endl;
    }
    return state == JobState::kSucceeded ? kExitOk : kExitFailure;
  });
}

int RunCancel(const JobIdOptions& options) {
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<Job> job = client.Cancel(options.id);
    if (!job.ok()) return FailCall(job.status());
    if (format == OutputFormat::kJson) {
      std::cout << nlohmann::json{{"id", job->id}, {"state", JobStateName(job->state)}}.dump()
                << std::endl;
    } else {
      std::cout << "job " << job->id << ": " << JobStateName(job->state) << std::endl;
    }
    return kExitOk;
  });
}

int RunResult(const JobIdOptions& options) {
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<TrainingResult> result = client.Result(options.id);
    if (!result.ok()) return FailCall(result.status());
    if (format == OutputFormat::kJson) {
      // Whether the test return was measured (0 test episodes: null).
      absl::StatusOr<Job> job = client.GetJob(options.id);
      if (!job.ok()) return FailCall(job.status());
      std::cout << ResultToJson(*result, job->spec.test_episodes > 0).dump() << std::endl;
    } else {
      std::cout << "job " << options.id << " after " << result->iterations
                << " iterations: test return " << absl::StrFormat("%.6g", result->test_return)
                << "\n  eta = " << Summary(result->dist.eta)
                << "\n  tau = " << Summary(result->dist.tau) << std::endl;
    }
    return kExitOk;
  });
}

struct HistoryOptions {
  explicit HistoryOptions(CLI::App* app)
      : job(app, {OutputFormat::kText, OutputFormat::kJson, OutputFormat::kCsv,
                  OutputFormat::kTensorBoard}) {
    app->add_option("--fields", fields,
                    "print only these IterationRecord fields (comma list, e.g. "
                    "mean_return,test_return), as one JSON object per line (type, iteration "
                    "and the fields; not with --output csv); the server then "
                    "sends only them (without eta, tau, eta_next, tau_next and direction it does "
                    "not even read the d-sized vectors)");
    app->add_option("--tensorboard-dir", tensorboard_dir,
                    "with --output tensorboard: write the learning curves to a TensorBoard "
                    "event file in DIR (created when missing; docs/observability.md)")
        ->type_name("DIR");
  }
  JobIdOptions job;
  std::string fields;
  std::string tensorboard_dir;
};

// `record`'s fields named in `fields` (and iteration) as a JSON object, by
// their names in rpgpe.v1.IterationRecord; an unset test_return is null.
nlohmann::json SelectedFieldsToJson(const IterationRecord& record,
                                    const std::vector<std::string>& fields) {
  const v1::IterationRecord proto = IterationRecordToProto(record);
  const google::protobuf::Reflection* reflection = proto.GetReflection();
  nlohmann::json out;
  out["type"] = "iteration";
  out["iteration"] = record.iteration;
  for (const std::string& name : fields) {
    const google::protobuf::FieldDescriptor* field = proto.GetDescriptor()->FindFieldByName(name);
    if (field == nullptr) continue;  // the server rejected unknown names already
    if (field->is_repeated()) {
      nlohmann::json values = nlohmann::json::array();
      for (int i = 0; i < reflection->FieldSize(proto, field); ++i) {
        values.push_back(reflection->GetRepeatedDouble(proto, field, i));
      }
      out[name] = std::move(values);
    } else if (field->has_presence() && !reflection->HasField(proto, field)) {
      out[name] = nullptr;
    } else if (field->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_INT64) {
      out[name] = reflection->GetInt64(proto, field);
    } else {
      out[name] = reflection->GetDouble(proto, field);
    }
  }
  return out;
}

// Streams the history page by page: each page's lines are printed as it
// arrives, so a long history starts printing at once and memory stays at
// one page.
int RunHistory(const HistoryOptions& options) {
  if (options.job.remote.output == "tensorboard" || !options.tensorboard_dir.empty()) {
    if (options.job.remote.output != "tensorboard" || !options.fields.empty()) {
      return ReportError(absl::InvalidArgumentError(
                             "--tensorboard-dir: only with --output tensorboard (and no --fields)"),
                         kExitUsage);
    }
    absl::StatusOr<std::unique_ptr<CoordinatorClient>> client =
        CoordinatorClient::Connect(options.job.remote.connection);
    if (!client.ok()) return ReportError(client.status(), kExitUsage);
    return HistoryToTensorBoard(**client, options.job.id, options.tensorboard_dir);
  }
  std::vector<std::string> fields;
  for (absl::string_view field : absl::StrSplit(options.fields, ',', absl::SkipWhitespace())) {
    fields.push_back(std::string(absl::StripAsciiWhitespace(field)));
  }
  if (!options.fields.empty() && fields.empty()) {
    return FailCall(absl::InvalidArgumentError(
        "--fields: a comma-separated list of IterationRecord field names, got ''"));
  }
  return WithClient(options.job.remote, [&](CoordinatorClient& client, OutputFormat format) {
    if (!fields.empty() && format == OutputFormat::kCsv) {
      return FailCall(absl::InvalidArgumentError(
          "--fields: prints JSON lines, not with --output csv (whose columns are fixed)"));
    }
    if (format == OutputFormat::kCsv) std::cout << HistoryCsvHeader() << "\n";
    absl::Status status =
        client.StreamHistory(options.job.id, fields, [&](const IterationRecord& record) {
          if (!fields.empty()) {
            std::cout << SelectedFieldsToJson(record, fields).dump() << "\n";
          } else if (format == OutputFormat::kJson) {
            std::cout << RecordToJson(record, /*include_timing=*/true).dump() << "\n";
          } else if (format == OutputFormat::kCsv) {
            std::cout << RecordToCsv(record) << "\n";
          } else {
            std::cout << FormatIterationText(record) << "\n";
          }
          return true;
        });
    std::cout << std::flush;
    if (!status.ok()) return FailCall(status);
    return kExitOk;
  });
}

// ------------------------------------------------------------------ list, workers

struct ListOptions {
  explicit ListOptions(CLI::App* app) : remote(app, kTextJsonCsv) {
    app->add_option("--state", states,
                    "only jobs in these states (repeatable or comma list): pending, "
                    "waiting_for_workers, running, succeeded, failed, cancelled")
        ->type_name("STATE")
        ->delimiter(',');
    app->add_option("--limit", limit, "only the N most recently submitted matching jobs (N >= 1)")
        ->type_name("N");
    app->add_option("--name", name,
                    "only jobs whose name matches: a glob over the whole name when PATTERN has "
                    "* or ?, else a substring")
        ->type_name("PATTERN");
  }
  RemoteFlags remote;
  std::vector<std::string> states;
  std::optional<int64_t> limit;
  std::string name;
};

// `text` matches glob `pattern` ('*' any run, '?' one character) as a whole.
bool GlobMatch(absl::string_view pattern, absl::string_view text) {
  size_t p = 0, t = 0, star = absl::string_view::npos, mark = 0;
  while (t < text.size()) {
    if (p < pattern.size() && (pattern[p] == '?' || pattern[p] == text[t])) {
      ++p;
      ++t;
    } else if (p < pattern.size() && pattern[p] == '*') {
      star = p++;
      mark = t;
    } else if (star != absl::string_view::npos) {
      p = star + 1;
      t = ++mark;
    } else {
      return false;
    }
  }
  while (p < pattern.size() && pattern[p] == '*') ++p;
  return p == pattern.size();
}

bool NameMatches(const std::string& pattern, const std::string& name) {
  if (pattern.empty()) return true;
  if (pattern.find_first_of("*?") == std::string::npos) {
    return name.find(pattern) != std::string::npos;
  }
  return GlobMatch(pattern, name);
}

const char kListColumnsHelp[] =
    "Columns of `rpgpe list`:\n"
    "  ID           the job id (for status, watch, history, result, cancel)\n"
    "  STATE        pending, waiting_for_workers, running, succeeded, failed, cancelled\n"
    "  ITERATION    completed iterations / iterations of the spec\n"
    "  ENV, METHOD  the environment and the estimator (pgpe, pgpe-ob, r-pgpe, r-pgpe-ob,\n"
    "               sys-pgpe)\n"
    "  MEAN RETURN  mean training return of the latest iteration; '-' before the first\n"
    "  TEST RETURN  the final test return of a succeeded job, else that of the latest test\n"
    "               iteration the coordinator holds; '-' when there is none\n"
    "  NAME         the job's label (--name at submit)\n"
    "Jobs are listed oldest first; --limit keeps the newest N of those that match.\n"
    "--output json prints {\"items\": [...]}, --output csv a header and one row per job\n"
    "(docs/cli-output.md).\n";

int RunList(const ListOptions& options) {
  std::vector<JobState> states;
  for (const std::string& text : options.states) {
    absl::StatusOr<JobState> state = ParseJobState(text);
    if (!state.ok())
      return ReportError(absl::InvalidArgumentError(absl::StrCat("--", state.status().message())),
                         kExitUsage);
    states.push_back(*state);
  }
  if (options.limit.has_value() && *options.limit < 1) {
    return ReportError(
        absl::InvalidArgumentError(absl::StrCat("--limit: must be >= 1, got ", *options.limit)),
        kExitUsage);
  }
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<std::vector<JobSummary>> all = client.ListJobs();
    if (!all.ok()) return FailCall(all.status());
    // Filtered here: ListJobs has no filter. The coordinator lists in
    // creation order.
    std::vector<JobSummary> jobs;
    for (JobSummary& job : *all) {
      if (!states.empty() && std::find(states.begin(), states.end(), job.state) == states.end()) {
        continue;
      }
      if (!NameMatches(options.name, job.name)) continue;
      jobs.push_back(std::move(job));
    }
    if (options.limit.has_value() && static_cast<int64_t>(jobs.size()) > *options.limit) {
      jobs.erase(jobs.begin(), jobs.end() - *options.limit);
    }
    if (format == OutputFormat::kJson) {
      nlohmann::json items = nlohmann::json::array();
      for (const JobSummary& job : jobs) items.push_back(JobSummaryToJson(job));
      std::cout << nlohmann::json{{"items", std::move(items)}}.dump() << std::endl;
      return kExitOk;
    }
    if (format == OutputFormat::kCsv) {
      std::cout << JobSummaryCsvHeader() << "\n";
      for (const JobSummary& job : jobs) std::cout << JobSummaryToCsv(job) << "\n";
      std::cout << std::flush;
      return kExitOk;
    }
    std::cout << absl::StrFormat("%-14s %-20s %-12s %-14s %-10s %12s %12s  %s\n", "ID", "STATE",
                                 "ITERATION", "ENV", "METHOD", "MEAN RETURN", "TEST RETURN",
                                 "NAME");
    auto number = [](std::optional<double> v) {
      return v.has_value() ? absl::StrFormat("%.4g", *v) : std::string("-");
    };
    for (const JobSummary& job : jobs) {
      std::cout << absl::StrFormat("%-14s %-20s %5d/%-6d %-14s %-10s %12s %12s  %s\n", job.id,
                                   JobStateName(job.state), job.iteration, job.iterations, job.env,
                                   job.method, number(job.mean_return), number(job.test_return),
                                   job.name);
    }
    std::cout << std::flush;
    return kExitOk;
  });
}

struct WorkersOptions {
  explicit WorkersOptions(CLI::App* app) : remote(app) {
    app->add_option("--release", release,
                    "lift the quarantine of this identity (or of this worker id's identity)")
        ->type_name("IDENTITY|ID");
  }
  RemoteFlags remote;
  std::string release;
};

std::string TimeLeft(int64_t until_unix_ms) {
  const int64_t left_ms = until_unix_ms - absl::ToUnixMillis(absl::Now());
  return left_ms <= 0 ? "expiring" : absl::StrFormat("%ds left", (left_ms + 999) / 1000);
}

int RunWorkers(const WorkersOptions& options) {
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    if (!options.release.empty()) {
      absl::StatusOr<std::vector<std::string>> released = client.ReleaseWorker(options.release);
      if (!released.ok()) return FailCall(released.status());
      if (format == OutputFormat::kJson) {
        std::cout << nlohmann::json{{"released", *released}}.dump() << std::endl;
        return kExitOk;
      }
      for (const std::string& identity : *released) std::cout << "released " << identity << "\n";
      std::cout << std::flush;
      return kExitOk;
    }
    std::vector<QuarantineInfo> quarantined;
    absl::StatusOr<std::vector<WorkerInfo>> workers = client.Workers(&quarantined);
    if (!workers.ok()) return FailCall(workers.status());
    if (format == OutputFormat::kJson) {
      // One object: the live workers and the quarantined identities.
      nlohmann::json items = nlohmann::json::array();
      for (const WorkerInfo& w : *workers) items.push_back(WorkerInfoToJson(w));
      nlohmann::json held = nlohmann::json::array();
      for (const QuarantineInfo& q : quarantined) held.push_back(QuarantineInfoToJson(q));
      std::cout
          << nlohmann::json{{"items", std::move(items)}, {"quarantined", std::move(held)}}.dump()
          << std::endl;
      return kExitOk;
    }
    std::cout << absl::StrFormat("%-14s %-22s %-8s %-10s %-10s %-10s %-12s %-10s %s\n", "ID",
                                 "ADDRESS", "THREADS", "CHUNKS", "FAILED", "ROLLOUTS", "STATE",
                                 "VERSION", "NAME");
    for (const WorkerInfo& w : *workers) {
      std::cout << absl::StrFormat("%-14s %-22s %-8d %-10d %-10d %-10d %-12s %-10s %s\n", w.id,
                                   w.address, w.threads, w.chunks_done, w.chunks_failed,
                                   w.rollouts_done, w.quarantined ? "QUARANTINED" : "ok",
                                   w.version.empty() ? "-" : w.version, w.name);
    }
    if (!quarantined.empty()) {
      std::cout << "\nquarantined identities (`rpgpe workers --release IDENTITY` lifts one):\n";
      for (const QuarantineInfo& q : quarantined) {
        std::cout << "  " << q.identity << " (" << TimeLeft(q.until_unix_ms) << "): " << q.reason
                  << "\n";
      }
    }
    std::cout << std::flush;
    return kExitOk;
  });
}

struct EnvsOptions {
  explicit EnvsOptions(CLI::App* app) : remote(app) {
    app->add_option("name", name, "show this environment's parameters with their ranges and docs");
    app->add_flag("--local", local,
                  "the environments compiled into this rpgpe (what `rpgpe local` runs), "
                  "fingerprinted here, instead of the coordinator's catalog");
    app->add_option("--plugin", plugins,
                    "with --local: also the environment of plugin PATH.so (repeatable)")
        ->type_name("PATH")
        ->expected(1)
        ->allow_extra_args(false)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  }
  RemoteFlags remote;
  std::string name;
  bool local = false;
  std::vector<std::string> plugins;
};

// The environments compiled into this binary, fingerprinted here, as the
// offers of one local "worker".
absl::StatusOr<std::vector<EnvironmentOffer>> LocalCatalog() {
  absl::StatusOr<std::vector<EnvironmentInfo>> catalog = FingerprintedCatalog();
  if (!catalog.ok()) return catalog.status();
  std::vector<EnvironmentOffer> offers;
  for (EnvironmentInfo& info : *catalog) offers.push_back({std::move(info), {"local"}, {"local"}});
  return offers;
}

void PrintOffers(const std::vector<EnvironmentOffer>& offers, const std::string& name) {
  if (name.empty()) {
    std::cout << absl::StrFormat("%-14s %-8s %-20s %-6s %-6s %-8s %s\n", "NAME", "VERSION",
                                 "FINGERPRINT", "STATE", "ACTION", "HORIZON", "WORKERS");
    for (const EnvironmentOffer& o : offers) {
      const EnvironmentInfo& e = o.descriptor;
      std::cout << absl::StrFormat("%-14s %-8s %-20s %-6d %-6d %-8d %s\n", e.name, e.version,
                                   e.fingerprint, e.state_dim, e.action_dim, e.defaults.horizon,
                                   absl::StrJoin(o.worker_names, ", "));
    }
    std::cout << "\n`rpgpe envs NAME` shows an environment's parameters (set them with "
                 "--env-param NAME=VALUE)\n";
    return;
  }
  for (const EnvironmentOffer& o : offers) {
    const EnvironmentInfo& e = o.descriptor;
    if (e.name != name) continue;
    std::cout << e.name << " " << e.version << " (" << e.fingerprint << "): " << e.description
              << "\n  state " << e.state_dim << ", action " << e.action_dim << "; default horizon "
              << e.defaults.horizon << ", discount " << e.defaults.discount << ", features "
              << e.defaults.features << (e.defaults.bias ? " with a bias" : "")
              << "\n  offered by: " << absl::StrJoin(o.worker_names, ", ") << "\n";
    if (e.params.empty()) {
      std::cout << "  no parameters\n";
      continue;
    }
    std::cout << absl::StrFormat("  %-24s %-10s %-20s %s\n", "PARAMETER", "DEFAULT", "RANGE",
                                 "MEANING");
    for (const EnvParam& p : e.params) {
      std::cout << absl::StrFormat("  %-24s %-10g %-20s %s\n", p.name, p.default_value,
                                   DescribeRange(p), p.doc);
    }
  }
}

int ShowOffers(const std::vector<EnvironmentOffer>& offers, const EnvsOptions& options,
               OutputFormat format) {
  if (!options.name.empty() &&
      std::none_of(offers.begin(), offers.end(),
                   [&](const EnvironmentOffer& o) { return o.descriptor.name == options.name; })) {
    std::vector<std::string> names;
    for (const EnvironmentOffer& o : offers) names.push_back(o.descriptor.name);
    return FailCall(absl::NotFoundError(
        absl::StrCat("no environment ", QuoteForMessage(options.name), " is offered",
                     options.local ? " by this rpgpe" : " by a live worker",
                     "; offered: ", names.empty() ? "none" : absl::StrJoin(names, ", "))));
  }
  if (format == OutputFormat::kJson) {
    // One object; with NAME, its one offer (or its offers at several versions).
    nlohmann::json items = nlohmann::json::array();
    for (const EnvironmentOffer& o : offers) {
      if (options.name.empty() || o.descriptor.name == options.name) {
        items.push_back(EnvironmentOfferToJson(o));
      }
    }
    std::cout << nlohmann::json{{"items", std::move(items)}}.dump() << "\n";
  } else {
    PrintOffers(offers, options.name);
  }
  std::cout << std::flush;
  return kExitOk;
}

int RunEnvs(const EnvsOptions& options) {
  if (!options.plugins.empty() && !options.local) {
    return ReportError(absl::InvalidArgumentError(
                           "--plugin: only with --local (the coordinator's catalog lists the "
                           "plugins its workers load)"),
                       kExitUsage);
  }
  if (options.local) {
    if (absl::Status s = LoadEnvironmentPlugins(options.plugins, &EnvironmentRegistry::Global());
        !s.ok()) {
      return ReportError(s, kExitUsage);
    }
    absl::StatusOr<OutputFormat> format = ParseOutputFormat("--output", options.remote.output);
    if (!format.ok()) return ReportError(format.status(), kExitUsage);
    absl::StatusOr<std::vector<EnvironmentOffer>> offers = LocalCatalog();
    if (!offers.ok()) return FailCall(offers.status());
    return ShowOffers(*offers, options, *format);
  }
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<std::vector<EnvironmentOffer>> offers = client.Environments();
    if (!offers.ok()) return FailCall(offers.status());
    return ShowOffers(*offers, options, format);
  });
}

}  // namespace

void RegisterRemoteCommands(CLI::App& app) {
  AddCommand(app, "submit", "Submit a job to the coordinator; prints its id", &RunSubmit);
  AddCommand(app, "status", "Show a job's state and progress", &RunStatus)->footer(StatusHelp());
  AddCommand(app, "watch", "Follow a job to its end; exit code 0 only when it succeeded", &RunWatch)
      ->footer(WatchHelp());
  AddCommand(app, "cancel", "Cancel an unfinished job", &RunCancel);
  AddCommand(app, "result", "Print a finished job's eta, tau and test return", &RunResult);
  AddCommand(app, "history", "Print every iteration of a job (the same lines as `rpgpe local`)",
             &RunHistory)
      ->footer(absl::StrCat(kIterationColumnsHelp,
                            "--output json prints one {\"type\": \"iteration\", ...} line per "
                            "iteration, --output csv a header and one row per iteration "
                            "(docs/cli-output.md).\n"));
  AddCommand(app, "list", "List the coordinator's jobs", &RunList)->footer(kListColumnsHelp);
  AddCommand(app, "workers",
             "List the connected rollout workers and quarantined identities; --release lifts a "
             "quarantine",
             &RunWorkers);
  AddCommand(app, "envs",
             "List the environments the live workers offer (name, version, fingerprint, "
             "parameters); --local for those compiled into this rpgpe",
             &RunEnvs);
}

}  // namespace rpgpe
