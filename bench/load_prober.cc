// rpgpe-loadtest's status prober (bench/load_prober.h).
#include "bench/load_prober.h"

#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <chrono>
#include <optional>
#include <random>

namespace rpgpe::loadtest {

struct StatusProber::Call {
  grpc::ClientContext context;
  std::string job_id;  // empty: ListJobs
  v1::GetJobRequest get_request;
  v1::Job job;
  v1::ListJobsResponse list;
  SteadyClock::time_point start;
};

StatusProber::StatusProber(const std::string& coordinator, double rate_per_s, int64_t deadline_ms)
    : deadline_ms_(deadline_ms),
      period_(std::chrono::duration_cast<SteadyClock::duration>(
          std::chrono::duration<double>(1.0 / rate_per_s))) {
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
  args.SetInt("rpgpe.loadtest.prober", 1);
  stub_ = v1::Coordinator::NewStub(
      grpc::CreateCustomChannel(coordinator, grpc::InsecureChannelCredentials(), args));
  start_ = SteadyClock::now();
  thread_ = std::thread([this] { Run(); });
}

void StatusProber::AddJob(const std::string& id) {
  std::lock_guard<std::mutex> lock(mu_);
  job_ids_.push_back(id);
}

void StatusProber::Stop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (stopping_) return;
    stopping_ = true;
    stop_time_ = SteadyClock::now();
  }
  cv_.notify_all();
  thread_.join();
  std::unique_lock<std::mutex> lock(mu_);
  cv_.wait(lock, [this] { return in_flight_ == 0; });
}

StatusProber::Result StatusProber::result() const {
  std::lock_guard<std::mutex> lock(mu_);
  Result r;
  r.calls = calls_;
  r.deadline_misses = misses_;
  r.errors = errors_;
  r.max_in_flight = max_in_flight_;
  r.first_error = first_error_;
  r.seconds = MsBetween(start_, stopping_ ? stop_time_ : SteadyClock::now()) / 1000.0;
  std::vector<double> all = get_job_ms_;
  all.insert(all.end(), list_jobs_ms_.begin(), list_jobs_ms_.end());
  r.all = Summarize(all);
  r.get_job = Summarize(get_job_ms_);
  r.list_jobs = Summarize(list_jobs_ms_);
  r.get_job_parts = get_job_parts_;
  r.list_jobs_parts = list_jobs_parts_;
  return r;
}

void StatusProber::Run() {
  std::mt19937_64 random(12345);
  SteadyClock::time_point next = SteadyClock::now();
  int64_t n = 0;
  while (true) {
    auto* call = new Call;
    {
      std::unique_lock<std::mutex> lock(mu_);
      if (cv_.wait_until(lock, next, [this] { return stopping_; })) {
        delete call;
        return;
      }
      if (n % 2 == 0 && !job_ids_.empty()) {
        call->job_id =
            job_ids_[std::uniform_int_distribution<size_t>(0, job_ids_.size() - 1)(random)];
      }
      max_in_flight_ = std::max<int64_t>(max_in_flight_, ++in_flight_);
    }
    ++n;
    call->context.set_deadline(DeadlineIn(deadline_ms_));
    AskForTiming(&call->context);
    call->start = SteadyClock::now();
    auto done = [this, call](grpc::Status status) { Finish(call, status); };
    if (!call->job_id.empty()) {
      call->get_request.set_job_id(call->job_id);
      stub_->async()->GetJob(&call->context, &call->get_request, &call->job, done);
    } else {
      stub_->async()->ListJobs(&call->context, &list_request_, &call->list, done);
    }
    next += period_;
    // Only if this thread itself was held up: do not burst to catch up.
    if (next < SteadyClock::now() - std::chrono::seconds(1)) next = SteadyClock::now();
  }
}

void StatusProber::Finish(Call* call, const grpc::Status& status) {
  const SteadyClock::time_point received = SteadyClock::now();
  const double ms = MsBetween(call->start, received);
  const std::optional<CallParts> parts =
      status.ok() ? PartsOf(call->context, call->start, received) : std::nullopt;
  std::lock_guard<std::mutex> lock(mu_);
  ++calls_;
  (call->job_id.empty() ? list_jobs_ms_ : get_job_ms_).push_back(ms);
  if (parts.has_value())
    (call->job_id.empty() ? list_jobs_parts_ : get_job_parts_).push_back(*parts);
  if (status.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED) {
    ++misses_;
  } else if (!status.ok()) {
    ++errors_;
  }
  if (!status.ok() && first_error_.empty()) {
    first_error_ = (call->job_id.empty() ? std::string("ListJobs") : "GetJob " + call->job_id) +
                   ": " + std::to_string(status.error_code()) + " " + status.error_message();
  }
  delete call;
  if (--in_flight_ == 0) cv_.notify_all();
}

}  // namespace rpgpe::loadtest
