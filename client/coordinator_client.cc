#include "client/coordinator_client.h"

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <type_traits>
#include <utility>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "client/command.h"
#include "proto/convert.h"
#include "proto/grpc_status.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "transport/coordinator_address.h"
#include "transport/transport_flags.h"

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

namespace {

using RpcStub = v1::Coordinator::Stub;

std::chrono::system_clock::time_point DeadlineIn(double seconds) {
  return std::chrono::system_clock::now() +
         std::chrono::microseconds(static_cast<int64_t>(1e6 * seconds));
}

// The status a command reports for a failed call.
absl::Status CallError(const grpc::Status& status, const std::string& address) {
  const auto code = static_cast<absl::StatusCode>(status.error_code());
  const std::string detail =
      absl::StrCat(absl::StatusCodeToString(code), ": ", status.error_message());
  // The coordinator answered that it cannot serve the call now (its job
  // store cannot take writes, or it is shutting down): its own words.
  if (code == absl::StatusCode::kUnavailable &&
      absl::StartsWith(status.error_message(), kServerUnavailablePrefix)) {
    return absl::Status(code, detail);
  }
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

// T for a conversion returning T or absl::StatusOr<T>.
template <typename T>
struct Converted {
  using type = T;
};
template <typename T>
struct Converted<absl::StatusOr<T>> {
  using type = T;
};

// A request naming job `id`.
template <typename Request>
Request ForJob(const std::string& id) {
  Request request;
  request.set_job_id(id);
  return request;
}

// Each element of `protos` converted by `convert` (T or StatusOr<T>); the
// first conversion error.
template <typename T, typename Protos, typename Convert>
absl::StatusOr<std::vector<T>> ConvertAll(const Protos& protos, Convert convert) {
  std::vector<T> out;
  out.reserve(protos.size());
  for (const auto& proto : protos) {
    absl::StatusOr<T> value = convert(proto);
    if (!value.ok()) return value.status();
    out.push_back(*std::move(value));
  }
  return out;
}

}  // namespace

struct CoordinatorClient::Stub {
  // Runs one unary call with the client's deadline and converts the
  // response with `convert` (returning T or StatusOr<T>): StatusOr<T>, the
  // call's error as CallError. Not wait_for_ready: the call waits for the
  // channel's connection attempt, and fails at once with UNAVAILABLE when
  // it fails (nothing listens: "Connection refused") instead of queueing
  // through the channel's reconnection backoff until the deadline. Callers
  // that ride out a coordinator restart retry on Unavailable (`rpgpe watch
  // --reconnect-seconds`).
  template <typename Request, typename Response, typename Convert>
  auto Call(grpc::Status (RpcStub::*method)(grpc::ClientContext*, const Request&, Response*),
            const Request& request, Convert convert) const
      -> absl::StatusOr<typename Converted<std::invoke_result_t<Convert, const Response&>>::type> {
    grpc::ClientContext context;
    context.set_deadline(DeadlineIn(timeout_seconds));
    context.set_wait_for_ready(false);
    Response response;
    const grpc::Status status = (stub.get()->*method)(&context, request, &response);
    if (!status.ok()) return CallError(status, address);
    return convert(response);
  }

  std::unique_ptr<RpcStub> stub;
  std::string address;         // the coordinator's, for messages
  double timeout_seconds = 0;  // each call's deadline
};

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
  stub->address = options.address;
  stub->timeout_seconds = options.timeout_seconds;
  return std::unique_ptr<CoordinatorClient>(
      new CoordinatorClient(std::move(options), std::move(stub)));
}

CoordinatorClient::CoordinatorClient(ConnectionOptions options, std::unique_ptr<Stub> stub)
    : options_(std::move(options)), stub_(std::move(stub)) {}

CoordinatorClient::~CoordinatorClient() = default;

absl::StatusOr<std::string> CoordinatorClient::Submit(const JobRequest& job) {
  v1::SubmitJobRequest request;
  *request.mutable_spec() = JobRequestToProto(job);
  return stub_->Call(&RpcStub::SubmitJob, request,
                     [](const v1::SubmitJobResponse& r) { return r.job_id(); });
}

absl::StatusOr<Job> CoordinatorClient::GetJob(const std::string& id) {
  return stub_->Call(&RpcStub::GetJob, ForJob<v1::GetJobRequest>(id), &JobFromProto);
}

absl::StatusOr<std::vector<JobSummary>> CoordinatorClient::ListJobs() {
  return stub_->Call(&RpcStub::ListJobs, v1::ListJobsRequest(), [](const v1::ListJobsResponse& r) {
    return ConvertAll<JobSummary>(r.jobs(), &JobSummaryFromProto);
  });
}

absl::StatusOr<Job> CoordinatorClient::Cancel(const std::string& id) {
  return stub_->Call(&RpcStub::CancelJob, ForJob<v1::CancelJobRequest>(id), &JobFromProto);
}

absl::Status CoordinatorClient::Delete(const std::string& id) {
  return stub_
      ->Call(&RpcStub::DeleteJob, ForJob<v1::DeleteJobRequest>(id),
             [](const v1::DeleteJobResponse&) { return true; })
      .status();
}

absl::StatusOr<Job> CoordinatorClient::Resume(const std::string& id) {
  return stub_->Call(&RpcStub::ResumeJob, ForJob<v1::ResumeJobRequest>(id), &JobFromProto);
}

absl::StatusOr<Job> CoordinatorClient::Fork(const std::string& id, int64_t iterations,
                                            const std::string& name) {
  v1::ForkJobRequest request = ForJob<v1::ForkJobRequest>(id);
  request.set_iterations(iterations);
  request.set_name(name);
  return stub_->Call(&RpcStub::ForkJob, request, &JobFromProto);
}

absl::StatusOr<TrainingResult> CoordinatorClient::Result(const std::string& id) {
  return stub_->Call(&RpcStub::GetResult, ForJob<v1::GetResultRequest>(id),
                     &TrainingResultFromProto);
}

absl::Status CoordinatorClient::StreamHistory(
    const std::string& id, const std::vector<std::string>& fields,
    const std::function<bool(const IterationRecord&)>& on_record) {
  v1::GetHistoryRequest request = ForJob<v1::GetHistoryRequest>(id);
  for (const std::string& field : fields) request.mutable_read_mask()->add_paths(field);
  while (true) {
    // The page's token for the next one ("" after the last), once every
    // record went to `on_record`.
    absl::StatusOr<std::string> next =
        stub_->Call(&RpcStub::GetHistory, request,
                    [&](const v1::GetHistoryResponse& r) -> absl::StatusOr<std::string> {
                      for (const v1::IterationRecord& record : r.records()) {
                        if (!on_record(IterationRecordFromProto(record))) {
                          return absl::CancelledError("history reading stopped");
                        }
                      }
                      return r.next_page_token();
                    });
    if (!next.ok()) return next.status();
    if (next->empty()) return absl::OkStatus();
    request.set_page_token(*next);
  }
}

absl::StatusOr<IterationRecord> CoordinatorClient::Record(const std::string& id,
                                                          int64_t iteration) {
  v1::GetHistoryRequest request = ForJob<v1::GetHistoryRequest>(id);
  request.set_from_iteration(iteration);
  request.set_page_size(1);
  return stub_->Call(&RpcStub::GetHistory, request,
                     [&](const v1::GetHistoryResponse& r) -> absl::StatusOr<IterationRecord> {
                       if (r.records_size() == 0 || r.records(0).iteration() != iteration) {
                         return absl::NotFoundError(absl::StrCat(
                             "job ", id, " has no committed record of iteration ", iteration));
                       }
                       return IterationRecordFromProto(r.records(0));
                     });
}

absl::StatusOr<std::vector<WorkerInfo>> CoordinatorClient::Workers(
    std::vector<QuarantineInfo>* quarantined) {
  return stub_->Call(&RpcStub::ListWorkers, v1::ListWorkersRequest(),
                     [quarantined](const v1::ListWorkersResponse& r) {
                       if (quarantined != nullptr) {
                         quarantined->clear();
                         for (const v1::QuarantineInfo& q : r.quarantined()) {
                           quarantined->push_back(QuarantineInfoFromProto(q));
                         }
                       }
                       return ConvertAll<WorkerInfo>(r.workers(), &WorkerInfoFromProto);
                     });
}

absl::StatusOr<std::vector<EnvironmentOffer>> CoordinatorClient::Environments() {
  return stub_->Call(&RpcStub::ListEnvironments, v1::ListEnvironmentsRequest(),
                     [](const v1::ListEnvironmentsResponse& r) {
                       return ConvertAll<EnvironmentOffer>(r.offers(), &EnvironmentOfferFromProto);
                     });
}

absl::StatusOr<std::vector<std::string>> CoordinatorClient::ReleaseWorker(
    const std::string& identity_or_id) {
  v1::ReleaseWorkerRequest request;
  request.set_identity(identity_or_id);
  return stub_->Call(&RpcStub::ReleaseWorker, request, [](const v1::ReleaseWorkerResponse& r) {
    return std::vector<std::string>(r.released().begin(), r.released().end());
  });
}

absl::StatusOr<std::string> CoordinatorClient::QuarantineWorker(const std::string& worker,
                                                                const std::string& reason,
                                                                int64_t duration_ms, bool evict) {
  v1::QuarantineWorkerRequest request;
  request.set_worker(worker);
  request.set_reason(reason);
  request.set_duration_ms(duration_ms);
  request.set_evict(evict);
  return stub_->Call(&RpcStub::QuarantineWorker, request,
                     [](const v1::QuarantineWorkerResponse& r) { return r.identity(); });
}

absl::Status CoordinatorClient::Watch(const std::string& id, int64_t from_iteration,
                                      std::optional<int64_t> tail, double max_seconds,
                                      const std::function<bool(const JobEvent&)>& on_event) {
  grpc::ClientContext context;
  context.set_deadline(DeadlineIn(max_seconds));
  context.set_wait_for_ready(false);  // fail fast when the coordinator is away
  v1::WatchJobRequest request = ForJob<v1::WatchJobRequest>(id);
  request.set_from_iteration(from_iteration);
  if (tail.has_value()) request.set_tail(*tail);
  request.set_max_records_per_event(kWatchRecordsPerEvent);
  std::unique_ptr<grpc::ClientReader<v1::WatchJobEvent>> reader =
      stub_->stub->WatchJob(&context, request);
  v1::WatchJobEvent proto;
  // An event of several records is handed on as one event per record, each
  // with the event's job (the job after its last record).
  auto hand_on = [&proto, &on_event](const JobEvent& event) -> absl::Status {
    if (!on_event(event)) return absl::CancelledError("watch stopped");
    if (!event.record.has_value()) return absl::OkStatus();  // more_records only follow a record
    JobEvent more;
    more.job = event.job;
    more.job_is_summary = event.job_is_summary;
    for (const v1::IterationRecord& record : proto.more_records()) {
      more.record = IterationRecordFromProto(record);
      if (!on_event(more)) return absl::CancelledError("watch stopped");
    }
    return absl::OkStatus();
  };
  while (reader->Read(&proto)) {
    absl::StatusOr<JobEvent> event = JobEventFromProto(proto);
    absl::Status handed = event.ok() ? hand_on(*event) : event.status();
    if (!handed.ok()) {
      context.TryCancel();
      (void)reader->Finish();
      return handed;
    }
  }
  const grpc::Status status = reader->Finish();
  if (status.error_code() == grpc::StatusCode::CANCELLED) {
    // Not ours (our own stop returned above): the server cancelled the
    // stream, as gRPC does to calls in flight or arriving while a
    // coordinator shuts down gracefully. A watcher rides that out exactly
    // as a crash: Unavailable, so that it reconnects.
    return absl::UnavailableError(absl::StrCat("the coordinator at ", options_.address,
                                               " ended the watch (", status.error_message(),
                                               "): shutting down?"));
  }
  if (!status.ok()) return CallError(status, options_.address);
  return absl::OkStatus();
}

}  // namespace rpgpe
