// rpgpe-loadtest's status prober: how fast does the coordinator answer the
// calls a user's `rpgpe status` and `rpgpe list` make while it is loaded?
//
//   StatusProber prober("127.0.0.1:" + std::to_string(port), /*rate_per_s=*/50,
//                       /*deadline_ms=*/2000);
//   prober.AddJob(job_id);  // each job submitted, as it is
//   ... the jobs run ...
//   prober.Stop();
//   const StatusProber::Result result = prober.result();
//
// GetJob on a random submitted job and ListJobs, alternately (ListJobs
// only until the first AddJob), at a steady rate from one thread of its
// own, each with a deadline and asking for the coordinator's timing trailer
// (bench/load_latency.h). Open loop: calls are started asynchronously on
// schedule, so a slow answer does not delay (and hide) the calls after it.
// A call that answers DEADLINE_EXCEEDED is a deadline miss; any other
// non-OK answer an error.
//
// Thread safety: every public method may be called from any thread.
#ifndef RPGPE_BENCH_LOAD_PROBER_H_
#define RPGPE_BENCH_LOAD_PROBER_H_

#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "bench/load_latency.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe::loadtest {

class StatusProber {
 public:
  // Starts probing `coordinator` (host:port) over a connection of its own
  // at `rate_per_s` (> 0) calls per second.
  StatusProber(const std::string& coordinator, double rate_per_s, int64_t deadline_ms);
  ~StatusProber() { Stop(); }

  // A job GetJob may pick from now on.
  void AddJob(const std::string& id);

  // Stops issuing calls and waits for those in flight (each has a deadline).
  // Idempotent.
  void Stop();

  struct Result {
    int64_t calls = 0;  // answered, whatever the answer
    int64_t deadline_misses = 0;
    int64_t errors = 0;  // other non-OK answers
    int64_t max_in_flight = 0;
    std::string first_error;
    double seconds = 0;  // from the start to Stop (or now)
    LatencySummary all, get_job, list_jobs;
    std::vector<CallParts> get_job_parts, list_jobs_parts;  // the OK answers with a trailer
  };
  Result result() const;
  // Snapshot for progress lines: answered calls, deadline misses.
  std::pair<int64_t, int64_t> calls_and_misses() const {
    std::lock_guard<std::mutex> lock(mu_);
    return {calls_, misses_};
  }

 private:
  struct Call;  // one call in flight (load_prober.cc)

  void Run();
  void Finish(Call* call, const grpc::Status& status);

  const int64_t deadline_ms_;
  const SteadyClock::duration period_;
  const v1::ListJobsRequest list_request_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
  SteadyClock::time_point start_;

  mutable std::mutex mu_;
  std::condition_variable cv_;
  bool stopping_ = false;              // guarded by mu_
  SteadyClock::time_point stop_time_;  // guarded by mu_
  std::vector<std::string> job_ids_;   // guarded by mu_
  int64_t in_flight_ = 0, max_in_flight_ = 0;
  int64_t calls_ = 0, misses_ = 0, errors_ = 0;
  std::string first_error_;
  std::vector<double> get_job_ms_, list_jobs_ms_;
  std::vector<CallParts> get_job_parts_, list_jobs_parts_;  // answered with a trailer
  std::thread thread_;
};

}  // namespace rpgpe::loadtest

#endif  // RPGPE_BENCH_LOAD_PROBER_H_
