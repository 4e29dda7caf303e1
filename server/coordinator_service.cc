#include "server/coordinator_service.h"

#include <memory>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "common/names.h"
#include "proto/convert.h"
#include "proto/grpc_status.h"

namespace rpgpe {
namespace {

grpc::Status RequireJobId(const std::string& id) {
  if (id.empty()) return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "job_id: required");
  if (id.size() > 128) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        "job_id: must be at most 128 characters");
  }
  return grpc::Status::OK;
}

// One WatchJob stream. The job manager's cursor is pulled by whoever holds
// the stream's single "turn" (in_flight_): the thread the manager wakes, or
// the one gRPC runs OnWriteDone on. A wake that comes while the turn is
// taken sets dirty_, and the holder pulls again before letting go, so no
// event is missed and the cursor is used by one thread at a time.
class WatchReactor final : public grpc::ServerWriteReactor<v1::WatchJobEvent> {
 public:
  // Finishes the stream at once with `status`.
  WatchReactor* Refuse(const grpc::Status& status) {
    {
      absl::MutexLock lock(&core_->mu);
      core_->turn_taken = true;
      core_->finished = true;
    }
    Finish(status);
    return this;
  }

  void Start(JobManager* jobs, const std::string& id, const JobManager::WatchStart& start) {
    std::weak_ptr<Core> weak = core_;
    absl::StatusOr<std::unique_ptr<JobManager::WatchCursor>> cursor =
        jobs->OpenWatch(id, start, [weak] {
          if (std::shared_ptr<Core> core = weak.lock()) core->Pump();
        });
    if (!cursor.ok()) {
      Refuse(ToGrpcStatus(cursor.status()));
      return;
    }
    {
      absl::MutexLock lock(&core_->mu);
      core_->cursor = *std::move(cursor);
    }
    core_->Pump();
  }

  // Each reaction holds its own reference: the stream may finish, and gRPC
  // delete the reactor (OnDone), while Pump is still returning.
  void OnWriteDone(bool ok) override {
    std::shared_ptr<Core> core = core_;
    if (!ok) {
      core->End(grpc::Status(grpc::StatusCode::CANCELLED, "the watcher went away"));
      return;
    }
    {
      absl::MutexLock lock(&core->mu);
      core->turn_taken = false;
    }
    core->Pump();
  }

  void OnCancel() override {
    std::shared_ptr<Core> core = core_;
    {
      absl::MutexLock lock(&core->mu);
      core->cancelled = true;
    }
    core->Pump();
  }

  void OnDone() override { delete this; }

 private:
  struct Core {
    explicit Core(WatchReactor* r) : reactor(r) {}

    // Sends the next event, finishes, or lets the turn go when there is
    // nothing to send.
    void Pump() {
      {
        absl::MutexLock lock(&mu);
        if (finished || cursor == nullptr) return;
        if (turn_taken) {
          dirty = true;
          return;
        }
        turn_taken = true;
      }
      while (true) {
        bool stop;
        {
          absl::MutexLock lock(&mu);
          dirty = false;
          stop = cancelled;
        }
        if (stop) {
          End(grpc::Status(grpc::StatusCode::CANCELLED, "watch cancelled"));
          return;
        }
        absl::StatusOr<JobManager::WatchCursor::Step> step = cursor->Next();
        if (!step.ok()) {
          End(ToGrpcStatus(step.status()));
          return;
        }
        switch (step->kind) {
          case JobManager::WatchCursor::Kind::kEvent:
            message = JobEventToProto(step->event);
            reactor->StartWrite(&message);  // OnWriteDone gives the turn back
            return;
          case JobManager::WatchCursor::Kind::kDone:
            End(grpc::Status::OK);
            return;
          case JobManager::WatchCursor::Kind::kNothingYet: {
            absl::MutexLock lock(&mu);
            if (dirty || cancelled) continue;
            turn_taken = false;
            return;
          }
        }
      }
    }

    // Finishes the stream once; the caller holds the turn (or a write
    // failed, which ends the stream anyway).
    void End(const grpc::Status& status) {
      {
        absl::MutexLock lock(&mu);
        if (finished) return;
        finished = true;
      }
      reactor->Finish(status);
    }

    WatchReactor* const reactor;
    absl::Mutex mu;
    bool turn_taken ABSL_GUARDED_BY(mu) = false;
    bool dirty ABSL_GUARDED_BY(mu) = false;
    bool cancelled ABSL_GUARDED_BY(mu) = false;
    bool finished ABSL_GUARDED_BY(mu) = false;
    // Set once before the first Pump; then used only by the turn's holder.
    std::unique_ptr<JobManager::WatchCursor> cursor;
    v1::WatchJobEvent message;  // the write in flight
  };

  std::shared_ptr<Core> core_ = std::make_shared<Core>(this);
};

}  // namespace

grpc::Status CoordinatorService::SubmitJob(grpc::ServerContext*, const v1::SubmitJobRequest* req,
                                           v1::SubmitJobResponse* resp) {
  if (!req->has_spec()) return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "spec: required");
  absl::StatusOr<std::string> id = jobs_->Submit(JobRequestFromProto(req->spec()));
  if (!id.ok()) return ToGrpcStatus(id.status());
  resp->set_job_id(*id);
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::GetJob(grpc::ServerContext*, const v1::GetJobRequest* req,
                                        v1::Job* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  absl::StatusOr<Job> job = jobs_->GetJob(req->job_id());
  if (!job.ok()) return ToGrpcStatus(job.status());
  *resp = JobToProto(*job);
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::ListJobs(grpc::ServerContext*, const v1::ListJobsRequest*,
                                          v1::ListJobsResponse* resp) {
  absl::StatusOr<std::vector<JobSummary>> jobs = jobs_->ListJobs();
  if (!jobs.ok()) return ToGrpcStatus(jobs.status());
  for (const JobSummary& job : *jobs) *resp->add_jobs() = JobSummaryToProto(job);
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::CancelJob(grpc::ServerContext*, const v1::CancelJobRequest* req,
                                           v1::Job* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  absl::StatusOr<Job> job = jobs_->Cancel(req->job_id());
  if (!job.ok()) return ToGrpcStatus(job.status());
  *resp = JobToProto(*job);
  return grpc::Status::OK;
}

grpc::ServerWriteReactor<v1::WatchJobEvent>* CoordinatorService::WatchJob(
    grpc::CallbackServerContext*, const v1::WatchJobRequest* req) {
  auto* reactor = new WatchReactor();
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return reactor->Refuse(s);
  if (req->from_iteration() < 0) {
    return reactor->Refuse(
        grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                     absl::StrCat("from_iteration: must be >= 0, got ", req->from_iteration())));
  }
  if (req->has_tail() && req->tail() < 0) {
    return reactor->Refuse(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                                        absl::StrCat("tail: must be >= 0, got ", req->tail())));
  }
  if (stopping_.load()) {
    return reactor->Refuse(
        grpc::Status(grpc::StatusCode::UNAVAILABLE, "coordinator is shutting down"));
  }
  JobManager::WatchStart start;
  start.from_iteration = req->from_iteration();
  if (req->has_tail()) start.tail = req->tail();
  reactor->Start(jobs_, req->job_id(), start);
  return reactor;
}

grpc::Status CoordinatorService::GetHistory(grpc::ServerContext*, const v1::GetHistoryRequest* req,
                                            v1::GetHistoryResponse* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  absl::StatusOr<std::vector<IterationRecord>> history = jobs_->History(req->job_id());
  if (!history.ok()) return ToGrpcStatus(history.status());
  for (const IterationRecord& record : *history) {
    *resp->add_records() = IterationRecordToProto(record);
  }
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::GetResult(grpc::ServerContext*, const v1::GetResultRequest* req,
                                           v1::JobResult* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  absl::StatusOr<TrainingResult> result = jobs_->Result(req->job_id());
  if (!result.ok()) return ToGrpcStatus(result.status());
  *resp = TrainingResultToProto(*result);
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::ListWorkers(grpc::ServerContext*, const v1::ListWorkersRequest*,
                                             v1::ListWorkersResponse* resp) {
  for (const WorkerEntry& w : workers_->List()) *resp->add_workers() = WorkerInfoToProto(w);
  for (const QuarantineInfo& q : workers_->Quarantined()) {
    *resp->add_quarantined() = QuarantineInfoToProto(q);
  }
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::ListEnvironments(grpc::ServerContext*,
                                                  const v1::ListEnvironmentsRequest*,
                                                  v1::ListEnvironmentsResponse* resp) {
  for (const EnvironmentOffer& offer : workers_->Catalog()) {
    *resp->add_offers() = EnvironmentOfferToProto(offer);
  }
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::ReleaseWorker(grpc::ServerContext*,
                                               const v1::ReleaseWorkerRequest* req,
                                               v1::ReleaseWorkerResponse* resp) {
  if (req->identity().empty() || req->identity().size() > 512) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        "identity: required, at most 512 bytes (a worker id or identity)");
  }
  const std::vector<std::string> released = workers_->Release(req->identity());
  if (released.empty()) {
    return grpc::Status(grpc::StatusCode::NOT_FOUND,
                        absl::StrCat("no quarantine for ", QuoteForMessage(req->identity()),
                                     "; `rpgpe workers` lists the quarantined identities"));
  }
  for (const std::string& identity : released) resp->add_released(identity);
  return grpc::Status::OK;
}

}  // namespace rpgpe
