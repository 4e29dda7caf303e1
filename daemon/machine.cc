#include "daemon/machine.h"

#include <sched.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <sstream>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace rpgpe {
namespace {

std::optional<std::string> ReadFirstLine(const std::string& path) {
  std::ifstream in(path);
  std::string line;
  if (!in || !std::getline(in, line)) return std::nullopt;
  return std::string(absl::StripAsciiWhitespace(line));
}

// controller -> cgroup path, from /proc/self/cgroup ("ID:controllers:path";
// the v2 entry has ID 0 and no controllers: key "").
std::map<std::string, std::string> CgroupPaths(const std::string& root) {
  std::map<std::string, std::string> paths;
  std::ifstream in(root + "/proc/self/cgroup");
  std::string line;
  while (std::getline(in, line)) {
    std::vector<std::string> parts = absl::StrSplit(line, absl::MaxSplits(':', 2));
    if (parts.size() != 3) continue;
    if (parts[1].empty()) {
      paths[""] = parts[2];
      continue;
    }
    for (absl::string_view controller : absl::StrSplit(parts[1], ',')) {
      paths[std::string(controller)] = parts[2];
    }
  }
  return paths;
}

// The first existing file among `dir + path + "/" + file` and `dir + "/" +
// file` (inside a container the cgroup namespace makes its own cgroup the
// mount's root).
std::optional<std::string> CgroupFile(const std::string& dir, const std::string& path,
                                      const std::string& file) {
  for (const std::string& candidate :
       {dir + (path == "/" ? "" : path) + "/" + file, dir + "/" + file}) {
    if (std::optional<std::string> line = ReadFirstLine(candidate)) return line;
  }
  return std::nullopt;
}

// The v2 hierarchy: /sys/fs/cgroup itself (unified) or /sys/fs/cgroup/unified (hybrid).
std::vector<std::string> V2Mounts(const std::string& root) {
  return {root + "/sys/fs/cgroup", root + "/sys/fs/cgroup/unified"};
}

constexpr int64_t kNoLimitAbove = int64_t{1} << 60;  // v1 reports "no limit" as ~2^63

}  // namespace

int64_t MachineLimits::memory_bytes() const {
  return cgroup_memory_bytes.has_value() ? std::min(physical_memory_bytes, *cgroup_memory_bytes)
                                         : physical_memory_bytes;
}

int MachineLimits::cpus() const {
  int n = std::max(1, affinity_cpus);
  if (cgroup_cpus.has_value() && *cgroup_cpus > 0) {
    n = std::min(n, static_cast<int>(std::ceil(*cgroup_cpus - 1e-9)));
  }
  return std::max(1, n);
}

MachineLimits ReadMachineLimits(const std::string& root) {
  MachineLimits limits;
  if (root.empty()) {
    limits.physical_memory_bytes =
        static_cast<int64_t>(sysconf(_SC_PHYS_PAGES)) * static_cast<int64_t>(sysconf(_SC_PAGESIZE));
    cpu_set_t set;
    CPU_ZERO(&set);
    limits.affinity_cpus = sched_getaffinity(0, sizeof(set), &set) == 0
                               ? CPU_COUNT(&set)
                               : static_cast<int>(std::thread::hardware_concurrency());
  } else {
    // A fake tree: "/proc/meminfo"-free; tests set these through files.
    int64_t bytes = 0;
    if (auto line = ReadFirstLine(root + "/physical_memory_bytes");
        line && absl::SimpleAtoi(*line, &bytes)) {
      limits.physical_memory_bytes = bytes;
    }
    int cpus = 1;
    if (auto line = ReadFirstLine(root + "/affinity_cpus");
        line && absl::SimpleAtoi(*line, &cpus)) {
      limits.affinity_cpus = cpus;
    }
  }
  const std::map<std::string, std::string> paths = CgroupPaths(root);

  // Memory: v2 memory.max, else v1 memory.limit_in_bytes.
  if (auto v2 = paths.find(""); v2 != paths.end()) {
    for (const std::string& mount : V2Mounts(root)) {
      if (std::optional<std::string> max = CgroupFile(mount, v2->second, "memory.max")) {
        int64_t bytes = 0;
        if (*max != "max" && absl::SimpleAtoi(*max, &bytes) && bytes > 0) {
          limits.cgroup_memory_bytes = bytes;
        }
        break;
      }
    }
  }
  if (!limits.cgroup_memory_bytes.has_value()) {
    if (auto v1 = paths.find("memory"); v1 != paths.end()) {
      if (std::optional<std::string> limit =
              CgroupFile(root + "/sys/fs/cgroup/memory", v1->second, "memory.limit_in_bytes")) {
        int64_t bytes = 0;
        if (absl::SimpleAtoi(*limit, &bytes) && bytes > 0 && bytes < kNoLimitAbove) {
          limits.cgroup_memory_bytes = bytes;
        }
      }
    }
  }

  // CPU: v2 cpu.max ("QUOTA PERIOD" or "max PERIOD"), else v1 CFS quota.
  if (auto v2 = paths.find(""); v2 != paths.end()) {
    for (const std::string& mount : V2Mounts(root)) {
      if (std::optional<std::string> max = CgroupFile(mount, v2->second, "cpu.max")) {
        std::vector<std::string> parts = absl::StrSplit(*max, ' ', absl::SkipEmpty());
        double quota = 0, period = 0;
        if (parts.size() == 2 && parts[0] != "max" && absl::SimpleAtod(parts[0], &quota) &&
            absl::SimpleAtod(parts[1], &period) && quota > 0 && period > 0) {
          limits.cgroup_cpus = quota / period;
        }
        break;
      }
    }
  }
  if (!limits.cgroup_cpus.has_value()) {
    for (const char* controller : {"cpu", "cpu,cpuacct"}) {
      auto v1 = paths.find(controller);
      if (v1 == paths.end()) continue;
      for (const std::string& dir :
           {root + "/sys/fs/cgroup/cpu", root + "/sys/fs/cgroup/cpu,cpuacct"}) {
        std::optional<std::string> quota_text = CgroupFile(dir, v1->second, "cpu.cfs_quota_us");
        std::optional<std::string> period_text = CgroupFile(dir, v1->second, "cpu.cfs_period_us");
        double quota = 0, period = 0;
        if (quota_text && period_text && absl::SimpleAtod(*quota_text, &quota) &&
            absl::SimpleAtod(*period_text, &period) && quota > 0 && period > 0) {
          limits.cgroup_cpus = quota / period;
          break;
        }
      }
      if (limits.cgroup_cpus.has_value()) break;
    }
  }
  return limits;
}

}  // namespace rpgpe
