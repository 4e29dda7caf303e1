#include "server/coordinator_service.h"

#include <algorithm>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/synchronization/mutex.h"
#include "common/names.h"
#include "google/protobuf/util/field_mask_util.h"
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
            // No buffer hint even when more is ready: a hinted write may
            // wait in gRPC for the next one, which waits for its OnWriteDone.
            reactor->StartWrite(&message);
            return;  // OnWriteDone gives the turn back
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
// The names of IterationRecord's fields (what read_mask may list), in field
// number order, and which of them are d-sized.
const std::vector<std::string>& RecordFieldNames() {
  static const std::vector<std::string>* names = [] {
    auto* out = new std::vector<std::string>;
    const google::protobuf::Descriptor* d = v1::IterationRecord::descriptor();
    for (int i = 0; i < d->field_count(); ++i) out->push_back(d->field(i)->name());
    return out;
  }();
  return *names;
}
bool IsVectorField(const std::string& name) {
  return name == "eta" || name == "tau" || name == "eta_next" || name == "tau_next" ||
         name == "direction";
}

// The iteration a page token names: the decimal text of a non-negative
// int64 (what GetHistory puts in next_page_token).
bool ParsePageToken(const std::string& token, int64_t* iteration) {
  if (token.empty() || token.size() > 19 || !std::all_of(token.begin(), token.end(), [](char c) {
        return absl::ascii_isdigit(static_cast<unsigned char>(c));
      })) {
    return false;
  }
  return absl::SimpleAtoi(token, iteration) && *iteration >= 0;
}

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

grpc::Status CoordinatorService::DeleteJob(grpc::ServerContext*, const v1::DeleteJobRequest* req,
                                           v1::DeleteJobResponse*) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  return ToGrpcStatus(jobs_->Delete(req->job_id()));
}

grpc::Status CoordinatorService::ResumeJob(grpc::ServerContext*, const v1::ResumeJobRequest* req,
                                           v1::Job* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  absl::StatusOr<Job> job = jobs_->Resume(req->job_id());
  if (!job.ok()) return ToGrpcStatus(job.status());
  *resp = JobToProto(*job);
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::ForkJob(grpc::ServerContext*, const v1::ForkJobRequest* req,
                                         v1::Job* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  if (req->iterations() < 1 || req->iterations() > kMaxIterations) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("iterations: the fork's number of iterations, in [1, ",
                                     kMaxIterations, "], got ", req->iterations()));
  }
  if (req->name().size() > kMaxJobNameBytes) {
    return grpc::Status(
        grpc::StatusCode::INVALID_ARGUMENT,
        absl::StrCat("name: at most ", kMaxJobNameBytes, " bytes, got ", req->name().size()));
  }
  absl::StatusOr<Job> job = jobs_->Fork(req->job_id(), req->iterations(), req->name());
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
  if (req->from_iteration() < 0) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("from_iteration: must be >= 0, got ", req->from_iteration()));
  }
  if (req->page_size() < 0 || req->page_size() > kHistoryMaxPageSize) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("page_size: must be in [0, ", kHistoryMaxPageSize,
                                     "] (0: the server default, ", kHistoryDefaultPageSize,
                                     "), got ", req->page_size()));
  }
  int64_t next = req->from_iteration();
  if (!req->page_token().empty() && !ParsePageToken(req->page_token(), &next)) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("page_token: ", QuoteForMessage(req->page_token()),
                                     " is not a token GetHistory returned (next_page_token)"));
  }
  // The mask, checked; iteration always comes back (the records say which
  // iteration they are).
  google::protobuf::FieldMask mask;
  RecordFields fields = RecordFields::kAll;
  if (req->read_mask().paths_size() > 0) {
    const std::vector<std::string>& names = RecordFieldNames();
    bool vectors = false;
    for (const std::string& path : req->read_mask().paths()) {
      if (std::find(names.begin(), names.end(), path) == names.end()) {
        return grpc::Status(
            grpc::StatusCode::INVALID_ARGUMENT,
            absl::StrCat("read_mask: unknown IterationRecord field ", QuoteForMessage(path),
                         "; accepted: ", absl::StrJoin(names, ", ")));
      }
      vectors = vectors || IsVectorField(path);
    }
    mask = req->read_mask();
    mask.add_paths("iteration");
    if (!vectors) fields = RecordFields::kScalars;
  }

  // Reads in growing chunks (1, 2, 4, ... records), each no larger than the
  // byte budget left divided by the largest record seen, so that a job with
  // large records is not read far past what the page can carry.
  const int64_t page_size = req->page_size() == 0 ? kHistoryDefaultPageSize : req->page_size();
  size_t bytes = 0;
  size_t largest = 0;
  int64_t chunk = 1;
  bool more = false;    // a record after this page is known to exist
  bool at_end = false;  // the committed history ended within this page
  while (resp->records_size() < page_size && !more && !at_end) {
    int64_t want = std::min<int64_t>(chunk, page_size - resp->records_size());
    if (largest > 0) {
      const size_t left = bytes < kHistoryPageBytes ? kHistoryPageBytes - bytes : 0;
      want = std::min<int64_t>(want, static_cast<int64_t>(left / largest) + 1);
    }
    absl::StatusOr<std::vector<IterationRecord>> records =
        jobs_->HistoryPage(req->job_id(), next, want, fields);
    if (!records.ok()) return ToGrpcStatus(records.status());
    for (const IterationRecord& record : *records) {
      v1::IterationRecord proto = IterationRecordToProto(record);
      if (mask.paths_size() > 0) google::protobuf::util::FieldMaskUtil::TrimMessage(mask, &proto);
      const size_t size = proto.ByteSizeLong();
      largest = std::max(largest, size);
      if (resp->records_size() > 0 && bytes + size > kHistoryPageBytes) {
        more = true;  // this record starts the next page
        break;
      }
      // A first record over the budget goes alone, if the reply can carry it
      // (its length prefix and the token take a few dozen bytes more).
      if (static_cast<int64_t>(size) + 64 > max_message_bytes_) {
        return grpc::Status(
            grpc::StatusCode::RESOURCE_EXHAUSTED,
            absl::StrCat("job ", req->job_id(), ": iteration ", record.iteration, " encodes to ",
                         size, " bytes, more than the server's max message size of ",
                         max_message_bytes_,
                         " bytes; ask for fewer fields with read_mask (e.g. without eta, tau, "
                         "eta_next, tau_next and direction)"));
      }
      *resp->add_records() = std::move(proto);
      bytes += size;
      next = record.iteration + 1;
    }
    if (!more && static_cast<int64_t>(records->size()) < want) at_end = true;
    chunk *= 2;
  }
  if (!more && !at_end) {
    // The page is full: is there a record after it? (The scalars only.)
    absl::StatusOr<std::vector<IterationRecord>> probe =
        jobs_->HistoryPage(req->job_id(), next, 1, RecordFields::kScalars);
    if (!probe.ok()) return ToGrpcStatus(probe.status());
    more = !probe->empty();
  }
  if (more) resp->set_next_page_token(absl::StrCat(next));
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
