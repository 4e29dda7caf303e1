#include "client/job_runner.h"

#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <map>
#include <mutex>
#include <thread>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/rollout_backend.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe {
namespace {

JobOutcome RunInProcess(const JobSpec& spec) {
  JobOutcome outcome;
  InProcessBackend backend(1);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(spec, &backend);
  if (!trainer.ok()) {
    outcome.status = trainer.status();
    return outcome;
  }
  TrainerState state = (*trainer)->InitialState();
  absl::StatusOr<TrainingResult> result =
      (*trainer)->Run(&state, [&](const IterationRecord& record, const TrainerState&) {
        outcome.records.push_back(record);
        return absl::OkStatus();
      });
  if (!result.ok()) {
    outcome.status = result.status();
  } else {
    outcome.result = *result;
  }
  return outcome;
}

class LocalJobRunner : public JobRunner {
 public:
  explicit LocalJobRunner(int parallel_jobs)
      : parallel_jobs_(parallel_jobs > 0
                           ? parallel_jobs
                           : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()))) {}

  absl::StatusOr<std::vector<JobOutcome>> RunAll(const std::vector<JobSpec>& specs,
                                                 const std::string& /*label*/,
                                                 const ProgressCallback& progress) override {
    std::vector<JobOutcome> outcomes(specs.size());
    std::atomic<size_t> next{0};
    std::mutex mu;
    int done = 0;
    auto work = [&] {
      for (size_t i = next++; i < specs.size(); i = next++) {
        outcomes[i] = RunInProcess(specs[i]);
        std::lock_guard<std::mutex> lock(mu);
        ++done;
        if (progress) progress(done, static_cast<int>(specs.size()));
      }
    };
    std::vector<std::thread> threads;
    const int n = std::min<int>(parallel_jobs_, static_cast<int>(specs.size()));
    for (int t = 0; t < n; ++t) threads.emplace_back(work);
    for (std::thread& t : threads) t.join();
    return outcomes;
  }

  std::string Describe() const override {
    return absl::StrCat("in-process (", parallel_jobs_, " jobs at a time)");
  }

 private:
  const int parallel_jobs_;
};

absl::Status FromGrpc(const grpc::Status& status, const std::string& what) {
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()),
                      absl::StrCat(what, ": ", status.error_message()));
}

class CoordinatorJobRunner : public JobRunner {
 public:
  CoordinatorJobRunner(std::string address, const TransportOptions& transport, int max_in_flight,
                       int64_t rpc_timeout_ms)
      : address_(std::move(address)),
        max_in_flight_(std::max(1, max_in_flight)),
        rpc_timeout_ms_(rpc_timeout_ms),
        stub_(v1::Coordinator::NewStub(ChannelFor(address_, transport))) {}

  absl::StatusOr<std::vector<JobOutcome>> RunAll(const std::vector<JobSpec>& specs,
                                                 const std::string& label,
                                                 const ProgressCallback& progress) override {
    std::vector<JobOutcome> outcomes(specs.size());
    std::map<std::string, size_t> in_flight;  // job id -> spec index
    size_t next = 0;
    int done = 0;
    while (done < static_cast<int>(specs.size())) {
      while (next < specs.size() && static_cast<int>(in_flight.size()) < max_in_flight_) {
        absl::StatusOr<std::string> id = Submit(specs[next], absl::StrCat(label, "-", next));
        if (!id.ok()) return id.status();
        in_flight[*id] = next++;
      }
      bool any_finished = false;
      for (auto it = in_flight.begin(); it != in_flight.end();) {
        absl::StatusOr<v1::Job> job = GetJob(it->first);
        if (!job.ok()) return job.status();
        if (job->state() != v1::JOB_STATE_SUCCEEDED && job->state() != v1::JOB_STATE_FAILED &&
            job->state() != v1::JOB_STATE_CANCELLED) {
          ++it;
          continue;
        }
        absl::StatusOr<JobOutcome> outcome = Collect(*job);
        if (!outcome.ok()) return outcome.status();
        outcomes[it->second] = std::move(*outcome);
        it = in_flight.erase(it);
        ++done;
        any_finished = true;
        if (progress) progress(done, static_cast<int>(specs.size()));
      }
      if (!any_finished && done < static_cast<int>(specs.size())) {
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
    }
    return outcomes;
  }

  std::string Describe() const override { return absl::StrCat("coordinator ", address_); }

 private:
  void SetDeadline(grpc::ClientContext* context) const {
    context->set_deadline(std::chrono::system_clock::now() +
                          std::chrono::milliseconds(rpc_timeout_ms_));
    // A coordinator that is (re)starting is waited for, within the deadline.
    context->set_wait_for_ready(true);
  }

  absl::StatusOr<std::string> Submit(const JobSpec& spec, const std::string& name) {
    grpc::ClientContext context;
    SetDeadline(&context);
    v1::SubmitJobRequest request;
    *request.mutable_spec() = JobSpecToProto(spec, name);
    v1::SubmitJobResponse response;
    grpc::Status status = stub_->SubmitJob(&context, request, &response);
    if (!status.ok()) return FromGrpc(status, absl::StrCat("submit to ", address_));
    return response.job_id();
  }

  absl::StatusOr<v1::Job> GetJob(const std::string& id) {
    grpc::ClientContext context;
    SetDeadline(&context);
    v1::GetJobRequest request;
    request.set_job_id(id);
    v1::Job job;
    grpc::Status status = stub_->GetJob(&context, request, &job);
    if (!status.ok()) return FromGrpc(status, absl::StrCat("status of ", id, " from ", address_));
    return job;
  }

  absl::StatusOr<JobOutcome> Collect(const v1::Job& job) {
    JobOutcome outcome;
    if (job.state() != v1::JOB_STATE_SUCCEEDED) {
      outcome.status = absl::AbortedError(
          absl::StrCat("job ", job.id(), " ", v1::JobState_Name(job.state()), ": ", job.error()));
      return outcome;
    }
    grpc::ClientContext context;
    SetDeadline(&context);
    v1::GetHistoryRequest request;
    request.set_job_id(job.id());
    v1::GetHistoryResponse history;
    grpc::Status status = stub_->GetHistory(&context, request, &history);
    if (!status.ok()) return FromGrpc(status, absl::StrCat("history of ", job.id()));
    for (const v1::IterationRecord& r : history.records()) {
      outcome.records.push_back(IterationRecordFromProto(r));
    }
    outcome.result.dist.eta = ToVector(job.result().eta());
    outcome.result.dist.tau = ToVector(job.result().tau());
    outcome.result.test_return = job.result().test_return();
    outcome.result.iterations = job.result().iterations();
    return outcome;
  }

  const std::string address_;
  const int max_in_flight_;
  const int64_t rpc_timeout_ms_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
};

}  // namespace

std::unique_ptr<JobRunner> NewLocalJobRunner(int parallel_jobs) {
  return std::make_unique<LocalJobRunner>(parallel_jobs);
}

std::unique_ptr<JobRunner> NewCoordinatorJobRunner(std::string address,
                                                   const TransportOptions& transport,
                                                   int max_in_flight, int64_t rpc_timeout_ms) {
  return std::make_unique<CoordinatorJobRunner>(std::move(address), transport, max_in_flight,
                                                rpc_timeout_ms);
}

}  // namespace rpgpe
