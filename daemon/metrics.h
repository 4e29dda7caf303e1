// Prometheus metrics of a daemon: counters, gauges and histograms with fixed
// buckets, collected in a Registry that renders them in the text exposition
// format 0.0.4 (https://prometheus.io/docs/instrumenting/exposition_formats/).
// No HTTP here: daemon/metrics_http.h serves Render() on --metrics-listen.
//
// A metric object belongs to the component that updates it (the dispatcher
// owns its latency histogram, say); the registry only points to it, so the
// component must outlive every Render() (the daemons stop the HTTP listener
// before they destroy their components). Values computed at scrape time
// (jobs by state, live workers) are callbacks.
//
//   metrics::Registry registry;
//   metrics::Counter iterations;
//   registry.Add("rpgpe_iterations_total", "Iterations published.", &iterations);
//   iterations.Increment();
//   registry.Render();
//   // # HELP rpgpe_iterations_total Iterations published.
//   // # TYPE rpgpe_iterations_total counter
//   // rpgpe_iterations_total 1
//
// Families are rendered in the order they were first registered, the series
// of a family in the order they were added. Names must match
// [a-zA-Z_:][a-zA-Z0-9_:]*, label names [a-zA-Z_][a-zA-Z0-9_]* (not "le"
// on a histogram, nor starting with "__"); a family's series share its type
// and help; a name or a type that breaks these rules is a programming error
// and aborts at registration (every registration happens at start-up).
//
// Thread safety: every class here is thread-safe; Add* may race with
// Render().
#ifndef RPGPE_DAEMON_METRICS_H_
#define RPGPE_DAEMON_METRICS_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"

namespace rpgpe::metrics {

// Label name -> value pairs of one series, in the order rendered.
using Labels = std::vector<std::pair<std::string, std::string>>;

// A value that only goes up (reset to 0 when the process starts).
class Counter {
 public:
  // `by` must be >= 0 (a negative or NaN increment is ignored).
  void Increment(double by = 1.0);
  double Value() const { return value_.load(std::memory_order_relaxed); }

 private:
  std::atomic<double> value_{0.0};
};

// A value that goes up and down.
class Gauge {
 public:
  void Set(double value) { value_.store(value, std::memory_order_relaxed); }
  void Add(double delta);
  double Value() const { return value_.load(std::memory_order_relaxed); }

 private:
  std::atomic<double> value_{0.0};
};

// Observations counted into buckets (-inf, b_0], (b_0, b_1], ...,
// (b_{n-1}, +inf), with their sum and count. Rendered cumulatively, as
// Prometheus wants: name_bucket{le="b_i"} = observations <= b_i, le="+Inf"
// = name_count.
class Histogram {
 public:
  // `upper_bounds`: finite and strictly increasing (else it aborts: the
  // bounds are constants of the code).
  explicit Histogram(std::vector<double> upper_bounds);

  // NaN is ignored (it belongs to no bucket and would poison the sum).
  void Observe(double value);

  struct Snapshot {
    std::vector<double> upper_bounds;  // b_0 .. b_{n-1}
    std::vector<uint64_t> cumulative;  // n + 1 entries: <= b_i, the last = count
    double sum = 0.0;
    uint64_t count = 0;
  };
  // A consistent view (bucket counts, sum and count of the same moment).
  Snapshot Read() const;

  const std::vector<double>& upper_bounds() const { return upper_bounds_; }

  // `count` bounds start, start * factor, start * factor^2, ... (start > 0,
  // factor > 1, count >= 1).
  static std::vector<double> ExponentialBounds(double start, double factor, int count);

 private:
  const std::vector<double> upper_bounds_;
  mutable absl::Mutex mu_;
  std::vector<uint64_t> counts_ ABSL_GUARDED_BY(mu_);  // per bucket, not cumulative; n + 1
  double sum_ ABSL_GUARDED_BY(mu_) = 0.0;
  uint64_t count_ ABSL_GUARDED_BY(mu_) = 0;
};

enum class Type { kCounter, kGauge, kHistogram };

// One series of a callback family: its labels and current value.
struct Sample {
  Labels labels;
  double value = 0.0;
};

class Registry {
 public:
  Registry() = default;
  Registry(const Registry&) = delete;
  Registry& operator=(const Registry&) = delete;

  // One series of family `name` (created with `help` on first use). The
  // pointee must outlive every Render().
  void Add(const std::string& name, const std::string& help, const Counter* counter,
           Labels labels = {});
  void Add(const std::string& name, const std::string& help, const Gauge* gauge,
           Labels labels = {});
  void Add(const std::string& name, const std::string& help, const Histogram* histogram,
           Labels labels = {});
  // A family (counter or gauge) whose series are read at each Render():
  // `read` returns them (any number, each with the family's label names).
  void AddCallback(const std::string& name, const std::string& help, Type type,
                   std::function<std::vector<Sample>()> read);

  // Every family in the text exposition format 0.0.4: "# HELP" and
  // "# TYPE" lines, then one line per series (a histogram: its buckets,
  // _sum and _count); each line ends in "\n".
  std::string Render() const;

 private:
  struct Series {
    Labels labels;
    const Counter* counter = nullptr;
    const Gauge* gauge = nullptr;
    const Histogram* histogram = nullptr;
  };
  struct Family {
    std::string name, help;
    Type type = Type::kCounter;
    std::vector<Series> series;
    std::function<std::vector<Sample>()> read;  // callback families
  };
  Family* FamilyLocked(const std::string& name, const std::string& help, Type type)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void AddSeries(const std::string& name, const std::string& help, Type type, Series series);

  mutable absl::Mutex mu_;
  std::vector<Family> families_ ABSL_GUARDED_BY(mu_);
};

// A sample value as the exposition format writes it: integers without a
// fraction ("3"), others in the shortest form that reads back to the same
// double ("0.1", "1e-05"), "+Inf", "-Inf", "NaN".
std::string FormatValue(double value);

// A label value escaped for the exposition format: \ -> \\, " -> \",
// newline -> \n.
std::string EscapeLabelValue(const std::string& value);

// HELP text escaped: \ -> \\, newline -> \n.
std::string EscapeHelp(const std::string& help);

}  // namespace rpgpe::metrics

#endif  // RPGPE_DAEMON_METRICS_H_
