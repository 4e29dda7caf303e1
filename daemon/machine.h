// What this process may use of the machine: memory and CPUs, from the
// physical machine, the CPU affinity mask and the cgroup limits (v1, v2 or
// the hybrid of both), so that defaults inside a container follow the
// container's limits, not the host's.
//
//   Memory: min(physical memory, cgroup memory.max (v2) or
//           memory.limit_in_bytes (v1)).
//   CPUs:   min(CPUs in sched_getaffinity, ceil(cgroup quota / period)) from
//           cpu.max (v2) or cpu.cfs_quota_us / cpu.cfs_period_us (v1); at
//           least 1.
// The cgroup of each controller is found through /proc/self/cgroup.
#ifndef RPGPE_DAEMON_MACHINE_H_
#define RPGPE_DAEMON_MACHINE_H_

#include <cstdint>
#include <optional>
#include <string>

namespace rpgpe {

struct MachineLimits {
  int64_t physical_memory_bytes = 0;
  std::optional<int64_t> cgroup_memory_bytes;  // unset: no limit
  int affinity_cpus = 1;
  std::optional<double> cgroup_cpus;  // quota / period; unset: no limit

  int64_t memory_bytes() const;  // the smaller of the two
  int cpus() const;              // at least 1
};

// Reads the limits; `root` prefixes /proc and /sys (tests pass a fake tree).
MachineLimits ReadMachineLimits(const std::string& root = "");

}  // namespace rpgpe

#endif  // RPGPE_DAEMON_MACHINE_H_
