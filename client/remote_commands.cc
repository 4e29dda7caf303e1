#include "client/remote_commands.h"

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <memory>
#include <string>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/command.h"
#include "client/job_flags.h"
#include "client/output.h"
#include "proto/convert.h"
#include "proto/transport.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe {
namespace {

std::string DefaultCoordinator() {
  const char* env = std::getenv("RPGPE_COORDINATOR");
  return env != nullptr && *env != '\0' ? env : "127.0.0.1:50051";
}

// Flags every coordinator command has.
struct ConnectionFlags {
  explicit ConnectionFlags(CLI::App* app) {
    app->add_option("--coordinator", address,
                    "coordinator HOST:PORT (default $RPGPE_COORDINATOR or 127.0.0.1:50051)")
        ->type_name("HOST:PORT");
    app->add_option("--timeout", timeout_seconds, "deadline of each call in seconds (default 10)")
        ->type_name("SECONDS")
        ->check(CLI::Range(0.001, 86400.0));
    app->add_option("--output", output, "text (default) or json")->type_name("FORMAT");
    AddTransportFlags(app, &transport, /*daemon=*/false);
  }

  TransportOptions transport;
  std::string address = DefaultCoordinator();
  double timeout_seconds = 10.0;
  std::string output = "text";
};

class Connection {
 public:
  // Resolves the TLS and token flags; check ok() before use.
  explicit Connection(const ConnectionFlags& flags) : flags_(flags), transport_(flags.transport) {
    status_ = ResolveTransport(&transport_, /*daemon=*/false);
    if (status_.ok()) stub_ = v1::Coordinator::NewStub(ChannelFor(flags.address, transport_));
  }

  bool ok() const { return status_.ok(); }
  const absl::Status& status() const { return status_; }

  v1::Coordinator::Stub* stub() { return stub_.get(); }

  // A deadline of `seconds` (default --timeout). With wait_for_ready the
  // call waits (within the deadline) for the channel to connect, so a
  // coordinator that is starting up is not reported as unreachable.
  void Prepare(grpc::ClientContext* context, double seconds = 0, bool wait_for_ready = true) const {
    context->set_deadline(std::chrono::system_clock::now() +
                          std::chrono::microseconds(static_cast<int64_t>(
                              1e6 * (seconds > 0 ? seconds : flags_.timeout_seconds))));
    context->set_wait_for_ready(wait_for_ready);
  }

  // Prints the error and returns the exit code for a failed call.
  int Fail(const grpc::Status& status) const {
    if (status.error_code() == grpc::StatusCode::UNAVAILABLE ||
        status.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED) {
      std::cerr << "error: cannot reach coordinator at " << flags_.address << " ("
                << absl::StatusCodeToString(static_cast<absl::StatusCode>(status.error_code()))
                << ": " << status.error_message() << ")" << std::endl;
      return kExitFailure;
    }
    std::cerr << "error: "
              << absl::StatusCodeToString(static_cast<absl::StatusCode>(status.error_code()))
              << ": " << status.error_message() << std::endl;
    return status.error_code() == grpc::StatusCode::INVALID_ARGUMENT ? kExitUsage : kExitFailure;
  }

 private:
  const ConnectionFlags& flags_;
  TransportOptions transport_;
  absl::Status status_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
};

std::string StateName(v1::JobState state) {
  std::string name = v1::JobState_Name(state);
  const std::string prefix = "JOB_STATE_";
  if (name.rfind(prefix, 0) == 0) name = name.substr(prefix.size());
  for (char& c : name) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return name;
}

bool IsFinal(v1::JobState s) {
  return s == v1::JOB_STATE_SUCCEEDED || s == v1::JOB_STATE_FAILED || s == v1::JOB_STATE_CANCELLED;
}

absl::StatusOr<OutputFormat> Format(const ConnectionFlags& flags) {
  return ParseOutputFormat("--output", flags.output);
}

// ------------------------------------------------------------------ submit

struct SubmitOptions {
  explicit SubmitOptions(CLI::App* app) : connection(app), job(app) {}
  ConnectionFlags connection;
  JobFlags job;
};

int RunSubmit(const SubmitOptions& options) {
  absl::StatusOr<OutputFormat> format = Format(options.connection);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  absl::StatusOr<v1::JobSpec> spec = options.job.ToProto();
  if (!spec.ok()) return ReportError(spec.status(), kExitUsage);
  Connection connection(options.connection);
  if (!connection.ok()) return ReportError(connection.status(), kExitUsage);
  grpc::ClientContext context;
  connection.Prepare(&context);
  v1::SubmitJobRequest request;
  *request.mutable_spec() = *spec;
  v1::SubmitJobResponse response;
  grpc::Status status = connection.stub()->SubmitJob(&context, request, &response);
  if (!status.ok()) return connection.Fail(status);
  if (*format == OutputFormat::kJson) {
    std::cout << nlohmann::json{{"id", response.job_id()}}.dump() << std::endl;
  } else {
    std::cout << response.job_id() << std::endl;
  }
  return kExitOk;
}

// ------------------------------------------------------------------ job-id commands

struct JobIdOptions {
  explicit JobIdOptions(CLI::App* app) : connection(app) {
    app->add_option("id", id, "job id (from `rpgpe submit` or `rpgpe list`)")->required();
  }
  ConnectionFlags connection;
  std::string id;
};

std::string Summary(const Eigen::VectorXd& v) {
  std::string out = "[";
  const Eigen::Index shown = std::min<Eigen::Index>(v.size(), 6);
  for (Eigen::Index i = 0; i < shown; ++i) {
    absl::StrAppend(&out, i ? ", " : "", absl::StrFormat("%.4g", v[i]));
  }
  if (v.size() > shown) absl::StrAppend(&out, ", ... (", v.size(), " in all)");
  return out + "]";
}

int RunStatus(const JobIdOptions& options) {
  absl::StatusOr<OutputFormat> format = Format(options.connection);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  Connection connection(options.connection);
  if (!connection.ok()) return ReportError(connection.status(), kExitUsage);
  grpc::ClientContext context;
  connection.Prepare(&context);
  v1::GetJobRequest request;
  request.set_job_id(options.id);
  v1::Job job;
  grpc::Status status = connection.stub()->GetJob(&context, request, &job);
  if (!status.ok()) return connection.Fail(status);
  if (*format == OutputFormat::kJson) {
    std::cout << ToJson(job) << std::endl;
    return kExitOk;
  }
  std::cout << "job " << job.id()
            << (job.spec().name().empty() ? "" : " (" + job.spec().name() + ")") << ": "
            << StateName(job.state()) << ", iteration " << job.iteration() << "/"
            << job.spec().iterations() << "\n";
  std::cout << "  " << job.spec().env().name() << " " << job.spec().method()
            << " N=" << job.spec().samples() << " T=" << job.spec().horizon()
            << " seed=" << job.spec().seed() << "\n";
  if (job.has_latest()) {
    std::cout << "  latest: " << FormatIterationText(IterationRecordFromProto(job.latest()))
              << "\n";
  }
  if (job.eta_size() > 0) {
    std::cout << "  lambda " << absl::StrFormat("%.1e", job.lambda()) << "\n";
    std::cout << "  eta = " << Summary(ToVector(job.eta())) << "\n";
    std::cout << "  tau = " << Summary(ToVector(job.tau())) << "\n";
  }
  if (job.state() == v1::JOB_STATE_SUCCEEDED) {
    std::cout << "  test return " << absl::StrFormat("%.6g", job.result().test_return()) << "\n";
  }
  if (!job.error().empty()) std::cout << "  error: " << job.error() << "\n";
  std::cout << std::flush;
  return kExitOk;
}

struct WatchOptions {
  explicit WatchOptions(CLI::App* app) : job(app) {
    app->add_option("--reconnect-seconds", reconnect_seconds,
                    "keep retrying this long when the coordinator goes away (default 30)")
        ->check(CLI::Range(0.0, 86400.0));
    app->add_option("--max-seconds", max_seconds,
                    "give up watching after this long (default 86400)")
        ->check(CLI::Range(0.001, 31.0 * 86400.0));
  }
  JobIdOptions job;
  double reconnect_seconds = 30;
  double max_seconds = 86400;
};

int RunWatch(const WatchOptions& options) {
  absl::StatusOr<OutputFormat> format = Format(options.job.connection);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  Connection connection(options.job.connection);
  if (!connection.ok()) return ReportError(connection.status(), kExitUsage);
  int64_t next = 0;
  v1::JobState state = v1::JOB_STATE_UNSPECIFIED;
  int64_t iterations = 0;
  std::string error;
  auto unavailable_since = std::chrono::steady_clock::time_point::max();
  while (true) {
    grpc::ClientContext context;
    // Fail fast when the coordinator is away; the loop reconnects.
    connection.Prepare(&context, options.max_seconds, /*wait_for_ready=*/false);
    v1::WatchJobRequest request;
    request.set_job_id(options.job.id);
    request.set_from_iteration(next);
    auto reader = connection.stub()->WatchJob(&context, request);
    v1::WatchJobEvent event;
    while (reader->Read(&event)) {
      unavailable_since = std::chrono::steady_clock::time_point::max();
      iterations = event.job().spec().iterations();
      error = event.job().error();
      if (event.has_record()) {
        const IterationRecord record = IterationRecordFromProto(event.record());
        next = record.iteration + 1;
        if (*format == OutputFormat::kJson) {
          std::cout << RecordToJson(record, /*include_timing=*/true).dump() << std::endl;
        } else {
          std::cout << FormatIterationText(record) << absl::StrFormat("  [%d/%d]", next, iterations)
                    << std::endl;
        }
      } else if (event.event_case() == v1::WatchJobEvent::kState) {
        state = event.state();
        if (*format == OutputFormat::kText) {
          std::cout << "job " << options.job.id << ": " << StateName(state) << std::endl;
        }
        if (state == v1::JOB_STATE_SUCCEEDED && *format == OutputFormat::kText) {
          std::cout << "test return " << absl::StrFormat("%.6g", event.job().result().test_return())
                    << std::endl;
        }
      }
    }
    grpc::Status status = reader->Finish();
    if (status.ok() || IsFinal(state)) break;
    if (status.error_code() == grpc::StatusCode::UNAVAILABLE) {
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
    return connection.Fail(status);
  }
  if (state == v1::JOB_STATE_FAILED && !error.empty()) {
    std::cerr << "job " << options.job.id << " failed: " << error << std::endl;
  }
  return state == v1::JOB_STATE_SUCCEEDED ? kExitOk : kExitFailure;
}

int RunCancel(const JobIdOptions& options) {
  absl::StatusOr<OutputFormat> format = Format(options.connection);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  Connection connection(options.connection);
  if (!connection.ok()) return ReportError(connection.status(), kExitUsage);
  grpc::ClientContext context;
  connection.Prepare(&context);
  v1::CancelJobRequest request;
  request.set_job_id(options.id);
  v1::Job job;
  grpc::Status status = connection.stub()->CancelJob(&context, request, &job);
  if (!status.ok()) return connection.Fail(status);
  if (*format == OutputFormat::kJson) {
    std::cout << nlohmann::json{{"id", job.id()}, {"state", StateName(job.state())}}.dump()
              << std::endl;
  } else {
    std::cout << "job " << job.id() << ": " << StateName(job.state()) << std::endl;
  }
  return kExitOk;
}

int RunResult(const JobIdOptions& options) {
  absl::StatusOr<OutputFormat> format = Format(options.connection);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  Connection connection(options.connection);
  if (!connection.ok()) return ReportError(connection.status(), kExitUsage);
  grpc::ClientContext context;
  connection.Prepare(&context);
  v1::GetResultRequest request;
  request.set_job_id(options.id);
  v1::JobResult result;
  grpc::Status status = connection.stub()->GetResult(&context, request, &result);
  if (!status.ok()) return connection.Fail(status);
  TrainingResult domain;
  domain.dist.eta = ToVector(result.eta());
  domain.dist.tau = ToVector(result.tau());
  domain.test_return = result.test_return();
  domain.iterations = result.iterations();
  if (*format == OutputFormat::kJson) {
    std::cout << ResultToJson(domain).dump() << std::endl;
  } else {
    std::cout << "job " << options.id << " after " << result.iterations()
              << " iterations: test return " << absl::StrFormat("%.6g", result.test_return())
              << "\n  eta = " << Summary(domain.dist.eta)
              << "\n  tau = " << Summary(domain.dist.tau) << std::endl;
  }
  return kExitOk;
}

int RunHistory(const JobIdOptions& options) {
  absl::StatusOr<OutputFormat> format = Format(options.connection);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  Connection connection(options.connection);
  if (!connection.ok()) return ReportError(connection.status(), kExitUsage);
  grpc::ClientContext context;
  connection.Prepare(&context);
  v1::GetHistoryRequest request;
  request.set_job_id(options.id);
  v1::GetHistoryResponse response;
  grpc::Status status = connection.stub()->GetHistory(&context, request, &response);
  if (!status.ok()) return connection.Fail(status);
  for (const v1::IterationRecord& proto : response.records()) {
    const IterationRecord record = IterationRecordFromProto(proto);
    if (*format == OutputFormat::kJson) {
      std::cout << RecordToJson(record, /*include_timing=*/true).dump() << "\n";
    } else {
      std::cout << FormatIterationText(record) << "\n";
    }
  }
  std::cout << std::flush;
  return kExitOk;
}

// ------------------------------------------------------------------ list, workers

struct ListOptions {
  explicit ListOptions(CLI::App* app) : connection(app) {}
  ConnectionFlags connection;
};

int RunList(const ListOptions& options) {
  absl::StatusOr<OutputFormat> format = Format(options.connection);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  Connection connection(options.connection);
  if (!connection.ok()) return ReportError(connection.status(), kExitUsage);
  grpc::ClientContext context;
  connection.Prepare(&context);
  v1::ListJobsResponse response;
  grpc::Status status = connection.stub()->ListJobs(&context, v1::ListJobsRequest(), &response);
  if (!status.ok()) return connection.Fail(status);
  if (*format == OutputFormat::kJson) {
    for (const v1::JobSummary& job : response.jobs()) std::cout << ToJson(job) << "\n";
    std::cout << std::flush;
    return kExitOk;
  }
  std::cout << absl::StrFormat("%-10s %-20s %-12s %-14s %-10s %12s  %s\n", "ID", "STATE",
                               "ITERATION", "ENV", "METHOD", "MEAN RETURN", "NAME");
  for (const v1::JobSummary& job : response.jobs()) {
    std::cout << absl::StrFormat("%-10s %-20s %5d/%-6d %-14s %-10s %12.4g  %s\n", job.id(),
                                 StateName(job.state()), job.iteration(), job.iterations(),
                                 job.env(), job.method(), job.mean_return(), job.name());
  }
  std::cout << std::flush;
  return kExitOk;
}

int RunWorkers(const ListOptions& options) {
  absl::StatusOr<OutputFormat> format = Format(options.connection);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  Connection connection(options.connection);
  if (!connection.ok()) return ReportError(connection.status(), kExitUsage);
  grpc::ClientContext context;
  connection.Prepare(&context);
  v1::ListWorkersResponse response;
  grpc::Status status =
      connection.stub()->ListWorkers(&context, v1::ListWorkersRequest(), &response);
  if (!status.ok()) return connection.Fail(status);
  if (*format == OutputFormat::kJson) {
    for (const v1::WorkerInfo& w : response.workers()) std::cout << ToJson(w) << "\n";
    std::cout << std::flush;
    return kExitOk;
  }
  std::cout << absl::StrFormat("%-14s %-22s %-8s %-10s %-10s %-10s  %s\n", "ID", "ADDRESS",
                               "THREADS", "BATCHES", "FAILED", "ROLLOUTS", "NAME");
  for (const v1::WorkerInfo& w : response.workers()) {
    std::cout << absl::StrFormat("%-14s %-22s %-8d %-10d %-10d %-10d  %s\n", w.worker_id(),
                                 w.address(), w.threads(), w.batches_done(), w.batches_failed(),
                                 w.rollouts_done(), w.name());
  }
  std::cout << std::flush;
  return kExitOk;
}

}  // namespace

void RegisterRemoteCommands(CLI::App& app) {
  {
    CLI::App* sub = app.add_subcommand("submit", "Submit a job to the coordinator; prints its id");
    auto options = std::make_shared<SubmitOptions>(sub);
    SetRunCallback(sub, [options] { return RunSubmit(*options); });
  }
  {
    CLI::App* sub = app.add_subcommand("status", "Show a job's state and progress");
    auto options = std::make_shared<JobIdOptions>(sub);
    SetRunCallback(sub, [options] { return RunStatus(*options); });
  }
  {
    CLI::App* sub =
        app.add_subcommand("watch", "Follow a job to its end; exit code 0 only when it succeeded");
    auto options = std::make_shared<WatchOptions>(sub);
    SetRunCallback(sub, [options] { return RunWatch(*options); });
  }
  {
    CLI::App* sub = app.add_subcommand("cancel", "Cancel an unfinished job");
    auto options = std::make_shared<JobIdOptions>(sub);
    SetRunCallback(sub, [options] { return RunCancel(*options); });
  }
  {
    CLI::App* sub = app.add_subcommand("result", "Print a finished job's eta, tau and test return");
    auto options = std::make_shared<JobIdOptions>(sub);
    SetRunCallback(sub, [options] { return RunResult(*options); });
  }
  {
    CLI::App* sub = app.add_subcommand(
        "history", "Print every iteration of a job (the same lines as `rpgpe local`)");
    auto options = std::make_shared<JobIdOptions>(sub);
    SetRunCallback(sub, [options] { return RunHistory(*options); });
  }
  {
    CLI::App* sub = app.add_subcommand("list", "List the coordinator's jobs");
    auto options = std::make_shared<ListOptions>(sub);
    SetRunCallback(sub, [options] { return RunList(*options); });
  }
  {
    CLI::App* sub = app.add_subcommand("workers", "List the registered rollout workers");
    auto options = std::make_shared<ListOptions>(sub);
    SetRunCallback(sub, [options] { return RunWorkers(*options); });
  }
}

}  // namespace rpgpe
