#include "server/coordinator_service.h"

#include "absl/strings/str_cat.h"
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

grpc::Status CoordinatorService::WatchJob(grpc::ServerContext* context,
                                          const v1::WatchJobRequest* req,
                                          grpc::ServerWriter<v1::WatchJobEvent>* writer) {
  if (grpc::Status s = RequireJobId(req->job_id()); !s.ok()) return s;
  if (req->from_iteration() < 0) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        absl::StrCat("from_iteration: must be >= 0, got ", req->from_iteration()));
  }
  absl::Status status = jobs_->Watch(
      req->job_id(), req->from_iteration(),
      [writer](const JobEvent& event) { return writer->Write(JobEventToProto(event)); },
      [this, context] { return context->IsCancelled() || stopping_.load(); });
  return ToGrpcStatus(status);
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
