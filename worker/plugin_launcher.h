// Starting, stopping and reaping plugin host processes (worker/plugin_host.h)
// from the worker: what the describe step (worker/plugin_catalog.h) and the
// chunk hosts (worker/plugin_sandbox.h) share.
//
// Example:
//   absl::StatusOr<std::unique_ptr<PluginHostProcess>> host =
//       PluginHostProcess::Start(config, {"/opt/envs/x.so"}, /*describe=*/true, &output);
//   ... frames on (*host)->socket() ...
//   (*host)->Reap(1000) || ((*host)->Stop(), true);
//   DescribeWaitStatus((*host)->status());
//
// Thread safety: one thread per PluginHostProcess. A host's parent-death
// signal follows the *thread* that started it: start hosts from threads
// that live as long as the hosts.
#ifndef RPGPE_WORKER_PLUGIN_LAUNCHER_H_
#define RPGPE_WORKER_PLUGIN_LAUNCHER_H_

#include <sys/types.h>

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "worker/plugin_output.h"

namespace rpgpe {

struct PluginHostConfig {
  // The executable of the hosts and the arguments before the host's own:
  // rpgpe-worker uses {"/proc/self/exe", {"--plugin-host"}}.
  std::string binary = "/proc/self/exe";
  std::vector<std::string> args = {"--plugin-host"};
  int64_t memory_limit_mb = 0;  // per host; 0: none (--plugin-memory-limit-mb)
};

// How a child ended, for messages: "killed by signal 6 (SIGABRT)" or
// "exited with status 3". Nothing process-specific (no pid), so that two
// workers meeting the same crash report the same message.
std::string DescribeWaitStatus(int status);

class PluginHostProcess {
 public:
  // Spawns `config.binary config.args [--describe] --memory-limit-mb MB
  // --plugin P...` (posix_spawn: never a fork of the worker) with fd 3 the
  // host's end of a socket pair, fds 1 and 2 one pipe whose read end goes to
  // `output` (labelled with the first plugin), fd 0 /dev/null, an empty
  // signal mask and default signal dispositions. Internal when it cannot
  // be started. `output` outlives the host.
  static absl::StatusOr<std::unique_ptr<PluginHostProcess>> Start(
      const PluginHostConfig& config, const std::vector<std::string>& plugins, bool describe,
      PluginOutputLog* output);

  // Closes the socket (a live host then exits), waits up to 2 s for the
  // host to exit, then stops it; reaped either way.
  ~PluginHostProcess();

  PluginHostProcess(const PluginHostProcess&) = delete;
  PluginHostProcess& operator=(const PluginHostProcess&) = delete;

  pid_t pid() const { return pid_; }
  int socket() const { return socket_; }
  bool reaped() const { return reaped_; }
  int status() const { return status_; }  // its wait status, once reaped

  // waitpid, polling every 10 ms up to `wait_ms` (-1: blocking). True once
  // reaped; its output is then logged to its end and the pipe closed.
  bool Reap(int wait_ms);
  // SIGTERM (the host's supervisor SIGKILLs everything below it and dies),
  // SIGKILL if it is still there after `grace_ms`; reaped.
  void Stop(int grace_ms = 1000);

 private:
  PluginHostProcess(pid_t pid, int socket, PluginOutputLog* output, int64_t output_id)
      : pid_(pid), socket_(socket), output_(output), output_id_(output_id) {}

  const pid_t pid_;
  const int socket_;
  PluginOutputLog* const output_;
  const int64_t output_id_;
  bool reaped_ = false;
  int status_ = 0;
};

}  // namespace rpgpe

#endif  // RPGPE_WORKER_PLUGIN_LAUNCHER_H_
