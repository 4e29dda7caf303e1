// Time source seam, so tests can drive heartbeat expiry without sleeping.
#ifndef RPGPE_SERVER_CLOCK_H_
#define RPGPE_SERVER_CLOCK_H_

#include <chrono>
#include <cstdint>

namespace rpgpe {

class Clock {
 public:
  virtual ~Clock() = default;
  // Milliseconds since the Unix epoch (wall clock, for records shown to users).
  virtual int64_t NowUnixMs() = 0;
  // Milliseconds of a monotonic clock (for timeouts).
  virtual int64_t MonotonicMs() = 0;
};

class SystemClock : public Clock {
 public:
  int64_t NowUnixMs() override {
    return std::chrono::duration_cast<std::chrono::milliseconds>(
               std::chrono::system_clock::now().time_since_epoch())
        .count();
  }
  int64_t MonotonicMs() override {
    return std::chrono::duration_cast<std::chrono::milliseconds>(
               std::chrono::steady_clock::now().time_since_epoch())
        .count();
  }
  static SystemClock* Get() {
    static SystemClock clock;
    return &clock;
  }
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_CLOCK_H_
