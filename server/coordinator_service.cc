#include "server/coordinator_service.h"

#include <algorithm>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "common/text.h"
#include "google/protobuf/util/field_mask_util.h"
#include "proto/convert.h"
#include "proto/grpc_status.h"
#include "server/history_pages.h"
#include "server/rpc_timing.h"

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

// The reply of a call that produced `value`: its error, or OK with
// to_proto(*value) in *resp.
template <typename T, typename Proto>
grpc::Status Reply(const absl::StatusOr<T>& value, Proto (*to_proto)(const T&), Proto* resp) {
  if (!value.ok()) return ToServerGrpcStatus(value.status());
  *resp = to_proto(*value);
  return grpc::Status::OK;
}

// One WatchJob stream. The job manager's cursor is pulled by whoever holds
// the stream's single "turn" (turn_taken): the thread the manager wakes, or
// the one gRPC runs OnWriteDone on. A wake that comes while the turn is
// taken sets dirty, and the holder pulls again before letting go, so no
// event is missed and the cursor is used by one thread at a time. A step
// pulled but not yet sent (pending, see Gather) is the next turn's first.
// A turn that gathers a batch makes up to max_records cursor pulls (store
// pages included for a watcher far behind); when a wake started it, that is
// on the hub's notifier thread, which other watchers' wakes then wait for.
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

  // `max_records`: records one event may carry (WatchJobRequest.max_records_per_event, checked;
  // 0 and 1 both mean one).
  void Start(JobManager* jobs, const std::string& id, const JobManager::WatchStart& start,
             int max_records) {
    core_->max_records = std::max(1, max_records);
    std::weak_ptr<Core> weak = core_;
    absl::StatusOr<std::unique_ptr<JobManager::WatchCursor>> cursor =
        jobs->OpenWatch(id, start, [weak] {
          if (std::shared_ptr<Core> core = weak.lock()) core->Pump();
        });
    if (!cursor.ok()) {
      Refuse(ToServerGrpcStatus(cursor.status()));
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
        // A pending record's `more` is from when it was pulled: try to gather after it anyway.
        const bool from_pending = pending.has_value();
        absl::StatusOr<JobManager::WatchCursor::Step> step =
            from_pending ? *std::move(pending) : cursor->Next();
        pending.reset();
        if (!step.ok()) {
          End(ToServerGrpcStatus(step.status()));
          return;
        }
        switch (step->kind) {
          case JobManager::WatchCursor::Kind::kEvent:
            message = JobEventToProto(step->event);
            if (max_records > 1 && (step->more || from_pending) && step->event.record.has_value() &&
                step->event.job_is_summary) {
              Gather();
            }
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

    // With `message` a record event (a summary's, not the stream's first)
    // and more ready: appends the records that follow it to more_records,
    // up to max_records in all and kBatchBytes of records, while the cursor
    // has them ready; the job becomes the last one's summary. The first
    // step that does not fit (a state, the end, an error, a record past
    // kBatchBytes) waits in `pending` for the next turn; a kNothingYet is
    // dropped (it consumed nothing). The caller holds the turn.
    void Gather() {
      size_t bytes = message.record().ByteSizeLong();
      std::optional<JobEvent> last;  // the last record gathered, without its record
      for (int count = 1; count < max_records; ++count) {
        absl::StatusOr<JobManager::WatchCursor::Step> next = cursor->Next();
        if (next.ok() && next->kind == JobManager::WatchCursor::Kind::kNothingYet) break;
        if (!next.ok() || next->kind != JobManager::WatchCursor::Kind::kEvent ||
            !next->event.record.has_value()) {
          pending = std::move(next);
          break;
        }
        v1::IterationRecord record = IterationRecordToProto(*next->event.record);
        const size_t size = record.ByteSizeLong();
        if (bytes + size > kBatchBytes) {
          pending = std::move(next);
          break;
        }
        bytes += size;
        *message.add_more_records() = std::move(record);
        next->event.record.reset();
        // emplace, not =: the same value, and GCC 12 no longer warns that the
        // record just reset may be read uninitialized (-Wmaybe-uninitialized).
        last.emplace(std::move(next->event));
        if (!next->more) break;
      }
      if (last.has_value()) {
        *message.mutable_job() = std::move(*JobEventToProto(*last).mutable_job());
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

    // Encoded records one batched event carries at most (its first record
    // alone may be larger): well under gRPC's 4 MiB default message limit.
    static constexpr size_t kBatchBytes = size_t{1} << 20;

    WatchReactor* const reactor;
    absl::Mutex mu;
    bool turn_taken ABSL_GUARDED_BY(mu) = false;
    bool dirty ABSL_GUARDED_BY(mu) = false;
    bool cancelled ABSL_GUARDED_BY(mu) = false;
    bool finished ABSL_GUARDED_BY(mu) = false;
    // Set once before the first Pump; then used only by the turn's holder.
    std::unique_ptr<JobManager::WatchCursor> cursor;
    int max_records = 1;
    // A step Gather took from the cursor but did not send: the next turn's first.
    std::optional<absl::StatusOr<JobManager::WatchCursor::Step>> pending;
    v1::WatchJobEvent message;  // the write in flight
  };

  std::shared_ptr<Core> core_ = std::make_shared<Core>(this);
};
// The names of IterationRecord's fields (what read_mask may list), in field
// number order.
const std::vector<std::string>& RecordFieldNames() {
  static const std::vector<std::string>* names = [] {
    auto* out = new std::vector<std::string>;
    const google::protobuf::Descriptor* d = v1::IterationRecord::descriptor();
    for (int i = 0; i < d->field_count(); ++i) out->push_back(d->field(i)->name());
    return out;
  }();
  return *names;
}
}  // namespace

grpc::Status CoordinatorService::SubmitJob(grpc::ServerContext* context,
                                           const v1::SubmitJobRequest* req,
                                           v1::SubmitJobResponse* resp) {
  RpcTimingTrailer timing(context);
  if (!req->has_spec()) return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "spec: required");
  absl::StatusOr<std::string> id = jobs_->Submit(JobRequestFromProto(req->spec()));
  if (!id.ok()) return ToServerGrpcStatus(id.status());
  resp->set_job_id(*id);
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::GetJob(grpc::ServerContext* context, const v1::GetJobRequest* req,
                                        v1::Job* resp) {
  RpcTimingTrailer timing(context);
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  return Reply(jobs_->GetJob(req->job_id()), JobToProto, resp);
}

grpc::Status CoordinatorService::ListJobs(grpc::ServerContext* context, const v1::ListJobsRequest*,
                                          v1::ListJobsResponse* resp) {
  RpcTimingTrailer timing(context);
  absl::StatusOr<std::vector<JobSummary>> jobs = jobs_->ListJobs();
  if (!jobs.ok()) return ToServerGrpcStatus(jobs.status());
  for (const JobSummary& job : *jobs) *resp->add_jobs() = JobSummaryToProto(job);
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::CancelJob(grpc::ServerContext*, const v1::CancelJobRequest* req,
                                           v1::Job* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  return Reply(jobs_->Cancel(req->job_id()), JobToProto, resp);
}

grpc::Status CoordinatorService::DeleteJob(grpc::ServerContext*, const v1::DeleteJobRequest* req,
                                           v1::DeleteJobResponse*) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  return ToServerGrpcStatus(jobs_->Delete(req->job_id()));
}

grpc::Status CoordinatorService::ResumeJob(grpc::ServerContext*, const v1::ResumeJobRequest* req,
                                           v1::Job* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  return Reply(jobs_->Resume(req->job_id()), JobToProto, resp);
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
  return Reply(jobs_->Fork(req->job_id(), req->iterations(), req->name()), JobToProto, resp);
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
  if (req->max_records_per_event() < 0 || req->max_records_per_event() > kMaxRecordsPerWatchEvent) {
    return reactor->Refuse(grpc::Status(
        grpc::StatusCode::INVALID_ARGUMENT,
        absl::StrCat("max_records_per_event: records one watch event may carry, in [0, ",
                     kMaxRecordsPerWatchEvent, "], got ", req->max_records_per_event())));
  }
  if (stopping_.load()) {
    return reactor->Refuse(
        grpc::Status(grpc::StatusCode::UNAVAILABLE, "coordinator is shutting down"));
  }
  JobManager::WatchStart start;
  start.from_iteration = req->from_iteration();
  if (req->has_tail()) start.tail = req->tail();
  reactor->Start(jobs_, req->job_id(), start, req->max_records_per_event());
  return reactor;
}

grpc::Status CoordinatorService::GetHistory(grpc::ServerContext*, const v1::GetHistoryRequest* req,
                                            v1::GetHistoryResponse* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  HistoryRequest request;
  request.from_iteration = req->from_iteration();
  request.page_size = req->page_size();
  request.page_token = req->page_token();
  request.mask.assign(req->read_mask().paths().begin(), req->read_mask().paths().end());
  absl::StatusOr<HistoryQuery> query = CheckHistoryQuery(request, RecordFieldNames());
  if (!query.ok()) return ToServerGrpcStatus(query.status());

  // Each record is encoded once: measured here, and the page (a prefix of
  // the records measured) moved into the reply.
  google::protobuf::FieldMask mask;
  for (const std::string& path : query->mask) mask.add_paths(path);
  std::vector<v1::IterationRecord> encoded;
  auto measure = [&mask, &encoded](const IterationRecord& record) {
    v1::IterationRecord proto = IterationRecordToProto(record);
    if (mask.paths_size() > 0) google::protobuf::util::FieldMaskUtil::TrimMessage(mask, &proto);
    const size_t size = proto.ByteSizeLong();
    encoded.push_back(std::move(proto));
    return size;
  };
  auto source = [this](const std::string& id, int64_t from, int64_t max_records,
                       RecordFields fields) {
    return jobs_->HistoryPage(id, from, max_records, fields);
  };
  absl::StatusOr<HistoryPageResult> page = ReadHistoryPage(req->job_id(), *query, source, measure,
                                                           HistoryPageLimits{max_message_bytes_});
  if (!page.ok()) return ToServerGrpcStatus(page.status());
  for (size_t i = 0; i < page->records.size(); ++i) *resp->add_records() = std::move(encoded[i]);
  if (!page->next_page_token.empty()) resp->set_next_page_token(page->next_page_token);
  return grpc::Status::OK;
}

grpc::Status CoordinatorService::GetResult(grpc::ServerContext*, const v1::GetResultRequest* req,
                                           v1::JobResult* resp) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  absl::StatusOr<TrainingResult> result = jobs_->Result(req->job_id());
  if (!result.ok()) return ToServerGrpcStatus(result.status());
  *resp = TrainingResultToProto(*result);
  // The best test's eta and tau double the message; when that would pass
  // the send limit (d beyond about max_message_bytes / 32), the result goes
  // without them rather than not at all (the checkpoint keeps them).
  if (static_cast<int64_t>(resp->ByteSizeLong()) > max_message_bytes_ - (64 << 10)) {
    *resp = TrainingResultToProto(*result, /*best_vectors=*/false);
  }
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
  for (const EnvironmentOffer& offer : *workers_->CatalogShared()) {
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

grpc::Status CoordinatorService::QuarantineWorker(grpc::ServerContext*,
                                                  const v1::QuarantineWorkerRequest* req,
                                                  v1::QuarantineWorkerResponse* resp) {
  if (req->worker().empty() || req->worker().size() > 512) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        "worker: required, at most 512 bytes (a worker id or identity)");
  }
  if (req->reason().size() > 1024) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "reason: at most 1024 bytes");
  }
  const std::string reason =
      req->reason().empty()
          ? std::string(req->evict() ? "evicted by an operator" : "quarantined by an operator")
          : absl::StrCat("by an operator: ", SanitizeForLog(req->reason(), 1024));
  absl::StatusOr<std::string> identity =
      req->evict() ? workers_->Evict(req->worker(), reason, req->duration_ms())
                   : workers_->QuarantineIdentity(req->worker(), reason, req->duration_ms());
  if (!identity.ok()) return ToServerGrpcStatus(identity.status());
  resp->set_identity(*identity);
  return grpc::Status::OK;
}

}  // namespace rpgpe
