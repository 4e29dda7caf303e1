// rpgpe-loadtest's latency figures (bench/load_latency.h).
#include "bench/load_latency.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <string>

#include "server/rpc_timing.h"

namespace rpgpe::loadtest {

// Nearest-rank percentiles.
LatencySummary Summarize(std::vector<double> values) {
  LatencySummary out;
  out.count = static_cast<int64_t>(values.size());
  if (values.empty()) return out;
  std::sort(values.begin(), values.end());
  auto rank = [&](double p) {
    const auto n = static_cast<double>(values.size());
    size_t index = static_cast<size_t>(std::ceil(p * n));
    index = std::clamp<size_t>(index, 1, values.size());
    return values[index - 1];
  };
  out.p50 = rank(0.50);
  out.p90 = rank(0.90);
  out.p99 = rank(0.99);
  out.max = values.back();
  return out;
}

nlohmann::json ToJson(const LatencySummary& s) {
  return {{"count", s.count},
          {"p50_ms", s.p50},
          {"p90_ms", s.p90},
          {"p99_ms", s.p99},
          {"max_ms", s.max}};
}

// Asks the coordinator for its timing trailer (before the call starts).
void AskForTiming(grpc::ClientContext* context) {
  context->AddMetadata(rpgpe::kRpcTimingRequestKey, "1");
}

// The parts of a finished call; nullopt when the answer had no trailer (an
// older coordinator, or a call that failed before its handler ran).
std::optional<CallParts> PartsOf(const grpc::ClientContext& context, SteadyClock::time_point sent,
                                 SteadyClock::time_point received) {
  const auto& trailers = context.GetServerTrailingMetadata();
  const auto it = trailers.find(rpgpe::kRpcTimingTrailerKey);
  if (it == trailers.end()) return std::nullopt;
  const std::string value(it->second.data(), it->second.size());
  const size_t comma = value.find(',');
  if (comma == std::string::npos || comma == 0 || comma + 1 == value.size()) return std::nullopt;
  // Two integers and nothing else; anything malformed is no breakdown.
  char* rest = nullptr;
  errno = 0;
  const long long start_ns = std::strtoll(value.c_str(), &rest, 10);
  if (errno != 0 || rest != value.c_str() + comma) return std::nullopt;
  const long long end_ns = std::strtoll(value.c_str() + comma + 1, &rest, 10);
  if (errno != 0 || rest != value.c_str() + value.size() || end_ns < start_ns) return std::nullopt;
  auto ns = [](SteadyClock::time_point t) -> int64_t {
    return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
  };
  // Differences in integer nanoseconds first (the clock's values are too
  // large for a double's 53 bits to keep every nanosecond), then in ms.
  auto ms = [](int64_t nanos) { return static_cast<double>(nanos) / 1e6; };
  CallParts parts;
  parts.total = ms(ns(received) - ns(sent));
  parts.to_handler = ms(static_cast<int64_t>(start_ns) - ns(sent));
  parts.handler = ms(static_cast<int64_t>(end_ns - start_ns));
  parts.from_handler = ms(ns(received) - static_cast<int64_t>(end_ns));
  return parts;
}

// Percentiles of each part, and where the slow tail's time goes: the mean
// of each part over the calls whose total is at least the p99 of totals
// (the p99 of a sum is not the sum of the parts' p99s).
nlohmann::json BreakdownJson(const std::vector<CallParts>& calls) {
  std::vector<double> total, to_handler, handler, from_handler;
  for (const CallParts& c : calls) {
    total.push_back(c.total);
    to_handler.push_back(c.to_handler);
    handler.push_back(c.handler);
    from_handler.push_back(c.from_handler);
  }
  const LatencySummary totals = Summarize(total);
  double tail_n = 0, tail_total = 0, tail_to = 0, tail_handler = 0, tail_from = 0;
  for (const CallParts& c : calls) {
    if (c.total < totals.p99) continue;
    ++tail_n;
    tail_total += c.total;
    tail_to += c.to_handler;
    tail_handler += c.handler;
    tail_from += c.from_handler;
  }
  auto mean = [tail_n](double sum) { return tail_n > 0 ? sum / tail_n : 0.0; };
  return {{"calls", calls.size()},
          {"total", ToJson(totals)},
          {"to_handler", ToJson(Summarize(to_handler))},
          {"handler", ToJson(Summarize(handler))},
          {"from_handler", ToJson(Summarize(from_handler))},
          {"tail_at_or_above_p99",
           {{"calls", tail_n},
            {"total_ms", mean(tail_total)},
            {"to_handler_ms", mean(tail_to)},
            {"handler_ms", mean(tail_handler)},
            {"from_handler_ms", mean(tail_from)}}}};
}

}  // namespace rpgpe::loadtest
