// rpgpe-loadtest's latency figures: the clock helpers every part of the load
// test shares, nearest-rank percentile summaries, a thread-safe log of
// latencies, and the split of one call's latency by the coordinator's timing
// trailer (server/rpc_timing.h).
//
//   grpc::ClientContext context;
//   AskForTiming(&context);                  // before the call starts
//   const SteadyClock::time_point sent = SteadyClock::now();
//   ... the call ...
//   const SteadyClock::time_point received = SteadyClock::now();
//   if (std::optional<CallParts> parts = PartsOf(context, sent, received)) calls.push_back(*parts);
//   nlohmann::json report = BreakdownJson(calls);
//
// Every latency is in ms. Thread safety: LatencyLog may be used from any
// thread; the rest are functions of their arguments.
#ifndef RPGPE_BENCH_LOAD_LATENCY_H_
#define RPGPE_BENCH_LOAD_LATENCY_H_

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <cstdint>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <vector>

namespace rpgpe::loadtest {

using SteadyClock = std::chrono::steady_clock;

// Seconds from start to now.
inline double SecondsSince(SteadyClock::time_point start) {
  return std::chrono::duration<double>(SteadyClock::now() - start).count();
}

// Milliseconds from a to b.
inline double MsBetween(SteadyClock::time_point a, SteadyClock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

// A gRPC deadline ms from now.
inline std::chrono::system_clock::time_point DeadlineIn(int64_t ms) {
  return std::chrono::system_clock::now() + std::chrono::milliseconds(ms);
}

// ------------------------------------------------------------------ latencies

struct LatencySummary {
  int64_t count = 0;
  double p50 = 0, p90 = 0, p99 = 0, max = 0;
};

// Nearest-rank percentiles; all zero for no values.
LatencySummary Summarize(std::vector<double> values);

// {"count", "p50_ms", "p90_ms", "p99_ms", "max_ms"}.
nlohmann::json ToJson(const LatencySummary& s);

// Latencies added from any thread, read back as a copy.
class LatencyLog {
 public:
  void Add(double ms) {
    std::lock_guard<std::mutex> lock(mu_);
    values_.push_back(ms);
  }
  std::vector<double> Values() const {
    std::lock_guard<std::mutex> lock(mu_);
    return values_;
  }

 private:
  mutable std::mutex mu_;
  std::vector<double> values_;
};

// ------------------------------------------------------------- breakdown

// One call's latency split by the coordinator's timing trailer
// (server/rpc_timing.h; one steady clock for both processes of this
// machine): the way to the handler (this process's send, the kernel, the
// coordinator's reading and queueing of the request), the handler, and the
// way back (serializing the reply, both sides' I/O, this process's
// completion). In ms.
struct CallParts {
  double total = 0, to_handler = 0, handler = 0, from_handler = 0;
};

// Asks the coordinator for its timing trailer (before the call starts).
void AskForTiming(grpc::ClientContext* context);

// The parts of a finished call; nullopt when the answer had no trailer (an
// older coordinator, or a call that failed before its handler ran) or a
// malformed one.
std::optional<CallParts> PartsOf(const grpc::ClientContext& context, SteadyClock::time_point sent,
                                 SteadyClock::time_point received);

// Percentiles of each part, and where the slow tail's time goes: the mean
// of each part over the calls whose total is at least the p99 of totals
// (the p99 of a sum is not the sum of the parts' p99s). Keys: "calls",
// "total", "to_handler", "handler", "from_handler" (each a ToJson summary)
// and "tail_at_or_above_p99".
nlohmann::json BreakdownJson(const std::vector<CallParts>& calls);

}  // namespace rpgpe::loadtest

#endif  // RPGPE_BENCH_LOAD_LATENCY_H_
