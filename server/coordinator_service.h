// The rpgpe.v1.Coordinator gRPC service: converts requests, validates what
// the domain layer cannot (required ids, sizes), delegates to the
// JobManager and WorkerRegistry, and converts absl::Status to grpc::Status
// at the edge. No computation on protobuf types happens here (GetHistory's
// paging is history_pages.h's; the service only measures the records'
// encoded size for it).
//
// Unary calls use gRPC's synchronous API (a thread of the server's pool per
// call in progress). WatchJob uses the callback API: a stream holds no
// thread while it waits; the job manager wakes it when there is something
// to send (JobManager::OpenWatch), and each write is started from the
// thread that woke it or completed the previous write.
#ifndef RPGPE_SERVER_COORDINATOR_SERVICE_H_
#define RPGPE_SERVER_COORDINATOR_SERVICE_H_

#include <atomic>
#include <cstddef>
#include <cstdint>

#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "server/job_manager.h"
#include "server/worker_registry.h"

namespace rpgpe {

class CoordinatorService final
    : public v1::Coordinator::WithCallbackMethod_WatchJob<v1::Coordinator::Service> {
 public:
  // `max_message_bytes`: the server's max send size (a history page never
  // exceeds it).
  CoordinatorService(JobManager* jobs, WorkerRegistry* workers,
                     int64_t max_message_bytes = 64 << 20)
      : jobs_(jobs), workers_(workers), max_message_bytes_(max_message_bytes) {}

  // Refuses new WatchJob streams (used on shutdown; open ones end when the
  // job manager shuts down).
  void StopWatches() { stopping_ = true; }

  grpc::Status SubmitJob(grpc::ServerContext*, const v1::SubmitJobRequest*,
                         v1::SubmitJobResponse*) override;
  grpc::Status GetJob(grpc::ServerContext*, const v1::GetJobRequest*, v1::Job*) override;
  grpc::Status ListJobs(grpc::ServerContext*, const v1::ListJobsRequest*,
                        v1::ListJobsResponse*) override;
  grpc::Status CancelJob(grpc::ServerContext*, const v1::CancelJobRequest*, v1::Job*) override;
  grpc::Status DeleteJob(grpc::ServerContext*, const v1::DeleteJobRequest*,
                         v1::DeleteJobResponse*) override;
  grpc::Status ResumeJob(grpc::ServerContext*, const v1::ResumeJobRequest*, v1::Job*) override;
  grpc::Status ForkJob(grpc::ServerContext*, const v1::ForkJobRequest*, v1::Job*) override;
  grpc::ServerWriteReactor<v1::WatchJobEvent>* WatchJob(grpc::CallbackServerContext*,
                                                        const v1::WatchJobRequest*) override;
  grpc::Status GetHistory(grpc::ServerContext*, const v1::GetHistoryRequest*,
                          v1::GetHistoryResponse*) override;
  grpc::Status GetResult(grpc::ServerContext*, const v1::GetResultRequest*,
                         v1::JobResult*) override;
  grpc::Status ListWorkers(grpc::ServerContext*, const v1::ListWorkersRequest*,
                           v1::ListWorkersResponse*) override;
  grpc::Status ListEnvironments(grpc::ServerContext*, const v1::ListEnvironmentsRequest*,
                                v1::ListEnvironmentsResponse*) override;
  grpc::Status ReleaseWorker(grpc::ServerContext*, const v1::ReleaseWorkerRequest*,
                             v1::ReleaseWorkerResponse*) override;
  grpc::Status QuarantineWorker(grpc::ServerContext*, const v1::QuarantineWorkerRequest*,
                                v1::QuarantineWorkerResponse*) override;

 private:
  JobManager* const jobs_;
  WorkerRegistry* const workers_;
  const int64_t max_message_bytes_;
  std::atomic<bool> stopping_{false};
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_COORDINATOR_SERVICE_H_
