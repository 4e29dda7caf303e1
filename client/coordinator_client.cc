#include "client/coordinator_client.h"

#include <grpcpp/grpcpp.h>

#include <chrono>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "client/command.h"
#include "net/coordinator_address.h"
#include "net/transport_flags.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe {

ConnectionFlags::ConnectionFlags(CLI::App* app) {
  const size_t before = app->get_options().size();
  options_.address = DefaultCoordinatorAddress();
  coordinator_option_ =
      app->add_option("--coordinator", options_.address,
                      "coordinator HOST:PORT (default $RPGPE_COORDINATOR or 127.0.0.1:50051)")
          ->type_name("HOST:PORT");
  app->add_option(
         "--timeout", options_.timeout_seconds,
         absl::StrCat("deadline of each call in seconds (default ", options_.timeout_seconds,
                      "; `watch` follows a job for --max-seconds)"))
      ->type_name("SECONDS")
      ->check(CLI::Range(0.001, 86400.0));
  AddTransportFlags(app, &options_.transport, /*daemon=*/false, /*dials=*/true);
  const std::vector<CLI::Option*> options = app->get_options();
  for (size_t i = before; i < options.size(); ++i) MarkGlobalFlag(options[i]);
}

struct CoordinatorClient::Stub {
  std::unique_ptr<v1::Coordinator::Stub> stub;
};

namespace {

std::chrono::system_clock::time_point DeadlineIn(double seconds) {
  return std::chrono::system_clock::now() +
         std::chrono::microseconds(static_cast<int64_t>(1e6 * seconds));
}

// The status a command reports for a failed call.
absl::Status CallError(const grpc::Status& status, const std::string& address) {
  const auto code = static_cast<absl::StatusCode>(status.error_code());
  const std::string detail =
      absl::StrCat(absl::StatusCodeToString(code), ": ", status.error_message());
  if (code == absl::StatusCode::kUnavailable || code == absl::StatusCode::kDeadlineExceeded) {
    // gRPC's message for a refused connection is deep in its detail
    // ("failed to connect to all addresses; last error: ...: Connection
    // refused"): say it first.
    const bool refused =
        code == absl::StatusCode::kUnavailable &&
        absl::StrContains(absl::AsciiStrToLower(status.error_message()), "connection refused");
    return absl::UnavailableError(absl::StrCat("cannot reach coordinator at ", address,
                                               refused ? ": connection refused" : "", " (", detail,
                                               ")"));
  }
  return absl::Status(code, detail);
}

}  // namespace

absl::StatusOr<std::unique_ptr<CoordinatorClient>> CoordinatorClient::Connect(
    ConnectionOptions options) {
  if (absl::Status s = ValidateHostPort("--coordinator", options.address); !s.ok()) return s;
  if (absl::Status s = ResolveTransport(&options.transport, /*daemon=*/false); !s.ok()) return s;
  if (absl::Status s = CheckDialAddress("--coordinator", options.address, options.transport);
      !s.ok()) {
    return absl::InvalidArgumentError(s.message());
  }
  auto stub = std::make_unique<Stub>();
  stub->stub = v1::Coordinator::NewStub(ChannelFor(options.address, options.transport));
  return std::unique_ptr<CoordinatorClient>(
      new CoordinatorClient(std::move(options), std::move(stub)));
}

CoordinatorClient::CoordinatorClient(ConnectionOptions options, std::unique_ptr<Stub> stub)
    : options_(std::move(options)), stub_(std::move(stub)) {}

CoordinatorClient::~CoordinatorClient() = default;

namespace {

// Runs one unary call with the client's deadline. Not wait_for_ready: the
// call waits for the channel's connection attempt, and fails at once with
// UNAVAILABLE when it fails (nothing listens: "Connection refused") instead
// of queueing through the channel's reconnection backoff until the
// deadline. Callers that ride out a coordinator restart retry on
// Unavailable (`rpgpe watch --reconnect-seconds`).
template <typename Request, typename Response, typename Method>
absl::Status Call(v1::Coordinator::Stub* stub, Method method, const Request& request,
                  Response* response, const ConnectionOptions& options) {
  grpc::ClientContext context;
  context.set_deadline(DeadlineIn(options.timeout_seconds));
  context.set_wait_for_ready(false);
  const grpc::Status status = (stub->*method)(&context, request, response);
  if (!status.ok()) return CallError(status, options.address);
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::string> CoordinatorClient::Submit(const JobRequest& job) {
  v1::SubmitJobRequest request;
  *request.mutable_spec() = JobRequestToProto(job);
  v1::SubmitJobResponse response;
  if (absl::Status s =
          Call(stub_->stub.get(), &v1::Coordinator::Stub::SubmitJob, request, &response, options_);
      !s.ok()) {
    return s;
  }
  return response.job_id();
}

absl::StatusOr<Job> CoordinatorClient::GetJob(const std::string& id) {
  v1::GetJobRequest request;
  request.set_job_id(id);
  v1::Job response;
  if (absl::Status s =
          Call(stub_->stub.get(), &v1::Coordinator::Stub::GetJob, request, &response, options_);
      !s.ok()) {
    return s;
  }
  return JobFromProto(response);
}

absl::StatusOr<std::vector<JobSummary>> CoordinatorClient::ListJobs() {
  v1::ListJobsResponse response;
  if (absl::Status s = Call(stub_->stub.get(), &v1::Coordinator::Stub::ListJobs,
                            v1::ListJobsRequest(), &response, options_);
      !s.ok()) {
    return s;
  }
  std::vector<JobSummary> jobs;
  for (const v1::JobSummary& proto : response.jobs()) {
    absl::StatusOr<JobSummary> job = JobSummaryFromProto(proto);
    if (!job.ok()) return job.status();
    jobs.push_back(*std::move(job));
  }
  return jobs;
}

absl::StatusOr<Job> CoordinatorClient::Cancel(const std::string& id) {
  v1::CancelJobRequest request;
  request.set_job_id(id);
  v1::Job response;
  if (absl::Status s =
          Call(stub_->stub.get(), &v1::Coordinator::Stub::CancelJob, request, &response, options_);
      !s.ok()) {
    return s;
  }
  return JobFromProto(response);
}

absl::Status CoordinatorClient::Delete(const std::string& id) {
  v1::DeleteJobRequest request;
  request.set_job_id(id);
  v1::DeleteJobResponse response;
  return Call(stub_->stub.get(), &v1::Coordinator::Stub::DeleteJob, request, &response, options_);
}

absl::StatusOr<Job> CoordinatorClient::Resume(const std::string& id) {
  v1::ResumeJobRequest request;
  request.set_job_id(id);
  v1::Job response;
  if (absl::Status s =
          Call(stub_->stub.get(), &v1::Coordinator::Stub::ResumeJob, request, &response, options_);
      !s.ok()) {
    return s;
  }
  return JobFromProto(response);
}

absl::StatusOr<Job> CoordinatorClient::Fork(const std::string& id, int64_t iterations,
                                            const std::string& name) {
  v1::ForkJobRequest request;
  request.set_job_id(id);
  request.set_iterations(iterations);
  request.set_name(name);
  v1::Job response;
  if (absl::Status s =
          Call(stub_->stub.get(), &v1::Coordinator::Stub::ForkJob, request, &response, options_);
      !s.ok()) {
    return s;
  }
  return JobFromProto(response);
}

absl::StatusOr<TrainingResult> CoordinatorClient::Result(const std::string& id) {
  v1::GetResultRequest request;
  request.set_job_id(id);
  v1::JobResult response;
  if (absl::Status s =
          Call(stub_->stub.get(), &v1::Coordinator::Stub::GetResult, request, &response, options_);
      !s.ok()) {
    return s;
  }
  return TrainingResultFromProto(response);
}

absl::StatusOr<std::vector<IterationRecord>> CoordinatorClient::History(const std::string& id) {
  std::vector<IterationRecord> records;
  if (absl::Status s = StreamHistory(id, {},
                                     [&records](const IterationRecord& record) {
                                       records.push_back(record);
                                       return true;
                                     });
      !s.ok()) {
    return s;
  }
  return records;
}

absl::Status CoordinatorClient::StreamHistory(
    const std::string& id, const std::vector<std::string>& fields,
    const std::function<bool(const IterationRecord&)>& on_record) {
  v1::GetHistoryRequest request;
  request.set_job_id(id);
  for (const std::string& field : fields) request.mutable_read_mask()->add_paths(field);
  while (true) {
    v1::GetHistoryResponse response;
    if (absl::Status s = Call(stub_->stub.get(), &v1::Coordinator::Stub::GetHistory, request,
                              &response, options_);
        !s.ok()) {
      return s;
    }
    for (const v1::IterationRecord& r : response.records()) {
      if (!on_record(IterationRecordFromProto(r))) {
        return absl::CancelledError("history reading stopped");
      }
    }
    if (response.next_page_token().empty()) return absl::OkStatus();
    request.set_page_token(response.next_page_token());
  }
}

absl::StatusOr<std::vector<WorkerInfo>> CoordinatorClient::Workers(
    std::vector<QuarantineInfo>* quarantined) {
  v1::ListWorkersResponse response;
  if (absl::Status s = Call(stub_->stub.get(), &v1::Coordinator::Stub::ListWorkers,
                            v1::ListWorkersRequest(), &response, options_);
      !s.ok()) {
    return s;
  }
  std::vector<WorkerInfo> workers;
  for (const v1::WorkerInfo& w : response.workers()) workers.push_back(WorkerInfoFromProto(w));
  if (quarantined != nullptr) {
    quarantined->clear();
    for (const v1::QuarantineInfo& q : response.quarantined()) {
      quarantined->push_back(QuarantineInfoFromProto(q));
    }
  }
  return workers;
}

absl::StatusOr<std::vector<EnvironmentOffer>> CoordinatorClient::Environments() {
  v1::ListEnvironmentsResponse response;
  if (absl::Status s = Call(stub_->stub.get(), &v1::Coordinator::Stub::ListEnvironments,
                            v1::ListEnvironmentsRequest(), &response, options_);
      !s.ok()) {
    return s;
  }
  std::vector<EnvironmentOffer> offers;
  for (const v1::EnvironmentOffer& o : response.offers()) {
    offers.push_back(EnvironmentOfferFromProto(o));
  }
  return offers;
}

absl::StatusOr<std::vector<std::string>> CoordinatorClient::ReleaseWorker(
    const std::string& identity_or_id) {
  v1::ReleaseWorkerRequest request;
  request.set_identity(identity_or_id);
  v1::ReleaseWorkerResponse response;
  if (absl::Status s = Call(stub_->stub.get(), &v1::Coordinator::Stub::ReleaseWorker, request,
                            &response, options_);
      !s.ok()) {
    return s;
  }
  return std::vector<std::string>(response.released().begin(), response.released().end());
}

absl::Status CoordinatorClient::Watch(const std::string& id, int64_t from_iteration,
                                      std::optional<int64_t> tail, double max_seconds,
                                      const std::function<bool(const JobEvent&)>& on_event) {
  grpc::ClientContext context;
  context.set_deadline(DeadlineIn(max_seconds));
  context.set_wait_for_ready(false);  // fail fast when the coordinator is away
  v1::WatchJobRequest request;
  request.set_job_id(id);
  request.set_from_iteration(from_iteration);
  if (tail.has_value()) request.set_tail(*tail);
  std::unique_ptr<grpc::ClientReader<v1::WatchJobEvent>> reader =
      stub_->stub->WatchJob(&context, request);
  v1::WatchJobEvent proto;
  while (reader->Read(&proto)) {
    absl::StatusOr<JobEvent> event = JobEventFromProto(proto);
    if (!event.ok() || !on_event(*event)) {
      context.TryCancel();
      (void)reader->Finish();
      if (!event.ok()) return event.status();
      return absl::CancelledError("watch stopped");
    }
  }
  const grpc::Status status = reader->Finish();
  if (!status.ok()) return CallError(status, options_.address);
  return absl::OkStatus();
}

}  // namespace rpgpe
