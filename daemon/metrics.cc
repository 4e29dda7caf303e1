#include "daemon/metrics.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "absl/strings/str_cat.h"

namespace rpgpe::metrics {
namespace {

[[noreturn]] void Misuse(const std::string& what) {
  std::fprintf(stderr, "metrics: %s\n", what.c_str());
  std::abort();
}

bool ValidName(const std::string& name, bool colons) {
  if (name.empty()) return false;
  for (size_t i = 0; i < name.size(); ++i) {
    const char c = name[i];
    const bool letter =
        (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || c == '_' || (colons && c == ':');
    if (!letter && !(i > 0 && c >= '0' && c <= '9')) return false;
  }
  return true;
}

void CheckLabels(const std::string& family, const Labels& labels, Type type) {
  for (const auto& [name, value] : labels) {
    if (!ValidName(name, /*colons=*/false) || name.rfind("__", 0) == 0 ||
        (type == Type::kHistogram && name == "le")) {
      Misuse(absl::StrCat("invalid label name '", name, "' in ", family));
    }
  }
}

void AtomicAdd(std::atomic<double>& a, double by) {
  double old = a.load(std::memory_order_relaxed);
  while (!a.compare_exchange_weak(old, old + by, std::memory_order_relaxed)) {
  }
}

// "{a="x",b="y"}" ("" without labels); `extra` is appended last (le).
std::string LabelText(const Labels& labels, const std::pair<std::string, std::string>* extra) {
  if (labels.empty() && extra == nullptr) return "";
  std::string out = "{";
  bool first = true;
  auto one = [&](const std::pair<std::string, std::string>& l) {
    if (!first) out += ',';
    first = false;
    absl::StrAppend(&out, l.first, "=\"", EscapeLabelValue(l.second), "\"");
  };
  for (const auto& l : labels) one(l);
  if (extra != nullptr) one(*extra);
  out += '}';
  return out;
}

const char* TypeName(Type type) {
  switch (type) {
    case Type::kCounter:
      return "counter";
    case Type::kGauge:
      return "gauge";
    case Type::kHistogram:
      return "histogram";
  }
  return "untyped";
}

}  // namespace

std::string FormatValue(double value) {
  if (std::isnan(value)) return "NaN";
  if (std::isinf(value)) return value > 0 ? "+Inf" : "-Inf";
  // Integers below 2^53 are exact as doubles: write them without exponent.
  if (value == std::trunc(value) && std::fabs(value) < 9007199254740992.0) {
    return absl::StrCat(static_cast<int64_t>(value));
  }
  char buffer[64];
  const std::to_chars_result r = std::to_chars(buffer, buffer + sizeof(buffer), value);
  return std::string(buffer, r.ptr);
}

namespace {

// `text` escaped for the text format: a backslash as two, a line feed as
// backslash-n and, when `quotes` (label values; not HELP text), a double
// quote as backslash-quote.
std::string EscapeText(const std::string& text, bool quotes) {
  std::string out;
  out.reserve(text.size());
  for (const char c : text) {
    if (c == '\\') {
      out += "\\\\";
    } else if (c == '"' && quotes) {
      out += "\\\"";
    } else if (c == '\n') {
      out += "\\n";
    } else {
      out += c;
    }
  }
  return out;
}

}  // namespace

std::string EscapeLabelValue(const std::string& value) {
  return EscapeText(value, /*quotes=*/true);
}

std::string EscapeHelp(const std::string& help) { return EscapeText(help, /*quotes=*/false); }

// ------------------------------------------------------------ values

void Counter::Increment(double by) {
  if (!(by >= 0.0)) return;  // negative or NaN
  AtomicAdd(value_, by);
}

void Gauge::Add(double delta) { AtomicAdd(value_, delta); }

Histogram::Histogram(std::vector<double> upper_bounds) : upper_bounds_(std::move(upper_bounds)) {
  for (size_t i = 0; i < upper_bounds_.size(); ++i) {
    if (!std::isfinite(upper_bounds_[i]) || (i > 0 && upper_bounds_[i] <= upper_bounds_[i - 1])) {
      Misuse("histogram bounds must be finite and strictly increasing");
    }
  }
  counts_.assign(upper_bounds_.size() + 1, 0);
}

void Histogram::Observe(double value) {
  if (std::isnan(value)) return;
  // The first bound >= value: buckets are (b_{i-1}, b_i].
  const size_t bucket = static_cast<size_t>(
      std::lower_bound(upper_bounds_.begin(), upper_bounds_.end(), value) - upper_bounds_.begin());
  absl::MutexLock lock(&mu_);
  ++counts_[bucket];
  sum_ += value;
  ++count_;
}

Histogram::Snapshot Histogram::Read() const {
  Snapshot s;
  s.upper_bounds = upper_bounds_;
  absl::MutexLock lock(&mu_);
  s.cumulative.resize(counts_.size());
  uint64_t running = 0;
  for (size_t i = 0; i < counts_.size(); ++i) {
    running += counts_[i];
    s.cumulative[i] = running;
  }
  s.sum = sum_;
  s.count = count_;
  return s;
}

std::vector<double> Histogram::ExponentialBounds(double start, double factor, int count) {
  if (!(start > 0.0) || !(factor > 1.0) || count < 1) {
    Misuse("ExponentialBounds: start > 0, factor > 1 and count >= 1");
  }
  std::vector<double> bounds;
  bounds.reserve(static_cast<size_t>(count));
  double bound = start;
  for (int i = 0; i < count; ++i) {
    bounds.push_back(bound);
    bound *= factor;
  }
  return bounds;
}

// ------------------------------------------------------------ registry

Registry::Family* Registry::FamilyLocked(const std::string& name, const std::string& help,
                                         Type type) {
  if (!ValidName(name, /*colons=*/true)) Misuse(absl::StrCat("invalid metric name '", name, "'"));
  for (Family& f : families_) {
    if (f.name != name) continue;
    if (f.type != type || f.help != help || f.read) {
      Misuse(absl::StrCat(name, " registered twice with another type, help or as a callback"));
    }
    return &f;
  }
  Family family;
  family.name = name;
  family.help = help;
  family.type = type;
  families_.push_back(std::move(family));
  return &families_.back();
}

void Registry::AddSeries(const std::string& name, const std::string& help, Type type,
                         Series series) {
  CheckLabels(name, series.labels, type);
  absl::MutexLock lock(&mu_);
  Family* family = FamilyLocked(name, help, type);
  for (const Series& s : family->series) {
    if (s.labels == series.labels) Misuse(absl::StrCat(name, ": the same labels twice"));
  }
  family->series.push_back(std::move(series));
}

void Registry::Add(const std::string& name, const std::string& help, const Counter* counter,
                   Labels labels) {
  AddSeries(name, help, Type::kCounter, Series{.labels = std::move(labels), .counter = counter});
}

void Registry::Add(const std::string& name, const std::string& help, const Gauge* gauge,
                   Labels labels) {
  AddSeries(name, help, Type::kGauge, Series{.labels = std::move(labels), .gauge = gauge});
}

void Registry::Add(const std::string& name, const std::string& help, const Histogram* histogram,
                   Labels labels) {
  AddSeries(name, help, Type::kHistogram,
            Series{.labels = std::move(labels), .histogram = histogram});
}

void Registry::AddCallback(const std::string& name, const std::string& help, Type type,
                           std::function<std::vector<Sample>()> read) {
  if (type == Type::kHistogram) Misuse(absl::StrCat(name, ": a callback cannot be a histogram"));
  if (!ValidName(name, /*colons=*/true)) Misuse(absl::StrCat("invalid metric name '", name, "'"));
  absl::MutexLock lock(&mu_);
  for (const Family& f : families_) {
    if (f.name == name) Misuse(absl::StrCat(name, " registered twice"));
  }
  Family family;
  family.name = name;
  family.help = help;
  family.type = type;
  family.read = std::move(read);
  families_.push_back(std::move(family));
}

std::string Registry::Render() const {
  // Callbacks run outside the lock: they take their components' locks.
  std::vector<Family> families;
  {
    absl::MutexLock lock(&mu_);
    families = families_;
  }
  std::string out;
  for (const Family& f : families) {
    absl::StrAppend(&out, "# HELP ", f.name, " ", EscapeHelp(f.help), "\n", "# TYPE ", f.name, " ",
                    TypeName(f.type), "\n");
    if (f.read) {
      for (const Sample& s : f.read()) {
        CheckLabels(f.name, s.labels, f.type);
        absl::StrAppend(&out, f.name, LabelText(s.labels, nullptr), " ", FormatValue(s.value),
                        "\n");
      }
      continue;
    }
    for (const Series& s : f.series) {
      if (s.counter != nullptr) {
        absl::StrAppend(&out, f.name, LabelText(s.labels, nullptr), " ",
                        FormatValue(s.counter->Value()), "\n");
      } else if (s.gauge != nullptr) {
        absl::StrAppend(&out, f.name, LabelText(s.labels, nullptr), " ",
                        FormatValue(s.gauge->Value()), "\n");
      } else if (s.histogram != nullptr) {
        const Histogram::Snapshot h = s.histogram->Read();
        for (size_t i = 0; i <= h.upper_bounds.size(); ++i) {
          const std::pair<std::string, std::string> le{
              "le", i < h.upper_bounds.size() ? FormatValue(h.upper_bounds[i]) : "+Inf"};
          absl::StrAppend(&out, f.name, "_bucket", LabelText(s.labels, &le), " ", h.cumulative[i],
                          "\n");
        }
        absl::StrAppend(&out, f.name, "_sum", LabelText(s.labels, nullptr), " ", FormatValue(h.sum),
                        "\n", f.name, "_count", LabelText(s.labels, nullptr), " ", h.count, "\n");
      }
    }
  }
  return out;
}

}  // namespace rpgpe::metrics
