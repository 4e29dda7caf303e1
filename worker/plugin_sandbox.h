// Crash isolation for plugin environments (common/env_plugin_loader.h).
//
// rpgpe-worker runs the chunks of plugin environments in child processes,
// *plugin hosts*: the worker binary itself re-executed (posix_spawn of
// /proc/self/exe, never a fork of the multithreaded gRPC process) with the
// hidden first argument --plugin-host, which loads the same plugins and
// serves sub-chunks over a socket (fd 3). A plugin that crashes kills its
// host, not the worker: the worker answers the chunk with
// FAILED_PRECONDITION naming the plugin, the environment, the iteration,
// the sample that was running and the signal or exit status, and a new host
// takes the next chunk. Built-in environments run in process as before.
//
// Rollout budget (RolloutProblem::rollout_budget_ms, when > 0): a host
// checks it after each step itself (RolloutRunner::Run) and answers with
// RolloutBudgetExceeded, which the worker passes on unchanged. For a step
// that never returns, the worker times every sample it waits for, from its
// 'S' frame (the first sample from when the request is sent): a sample still
// running 1 s (the grace that lets the host's own check answer first) past
// its budget gets its host killed (SIGKILL, reaped) and the chunk answered
// with exactly RolloutBudgetExceeded(environment, kind, iteration, that
// sample, budget), the error the host itself would have given; a new host
// takes the next chunk.
//
// Protocol (both directions on one AF_UNIX stream socket): frames of a
// 4-byte little-endian payload length, a 1-byte type and the payload.
//   worker -> host  'C'  v1::ChunkRequest (the sub-chunk [lo, hi) to run)
//   host -> worker  'S'  8-byte little-endian index: this sample starts now
//   host -> worker  'R'  v1::ChunkResult (the sub-chunk's results or error)
// A host evaluates one request at a time with worker/chunk_evaluator's
// EvaluateChunk (so its checks and results are exactly the in-process
// ones). It exits when the socket closes (and on its parent's death).
//
// Thread safety: Evaluate may be called from several threads at once (the
// worker's chunk threads); each host serves one thread at a time.
#ifndef RPGPE_WORKER_PLUGIN_SANDBOX_H_
#define RPGPE_WORKER_PLUGIN_SANDBOX_H_

#include <sys/types.h>

#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "common/rollout_backend.h"
#include "common/thread_pool.h"

namespace rpgpe {

struct PluginSandboxOptions {
  // The executable of the hosts and the arguments before the plugin flags:
  // rpgpe-worker uses {"/proc/self/exe", {"--plugin-host"}}.
  std::string host_binary = "/proc/self/exe";
  std::vector<std::string> host_args = {"--plugin-host"};
  // Every plugin path, in load order (each host loads them all).
  std::vector<std::string> plugins;
  // Environment name -> the plugin it comes from. Batches of other
  // environments go to the in-process backend.
  std::map<std::string, std::string> plugin_of_env;
  int hosts = 1;  // at most this many hosts (one per rollout thread), >= 1
};

class PluginSandboxBackend : public RolloutBackend {
 public:
  // `in_process` evaluates the built-in environments and outlives this.
  PluginSandboxBackend(PluginSandboxOptions options, RolloutBackend* in_process);
  ~PluginSandboxBackend() override;  // closes and reaps every host

  // Plugin environments: the batch split into at most `hosts` contiguous
  // parts, each run by a host. Errors (lowest sample index first):
  // FailedPrecondition for a host that died (message as above) or what the
  // environment reported; ResourceExhausted (RolloutBudgetExceeded) for a
  // sample past its rollout budget (its host killed 1 s past it, as above);
  // Cancelled once batch.cancel is set (the hosts running it are killed);
  // Internal when no host can be started.
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override;

  // Hosts started so far (a crash makes the next chunk start one more).
  int64_t hosts_started() const { return hosts_started_.load(); }

 private:
  class Host;
  absl::StatusOr<std::unique_ptr<Host>> Acquire();
  void Release(std::unique_ptr<Host> host);

  const PluginSandboxOptions options_;
  RolloutBackend* const in_process_;
  ThreadPool pool_;
  std::atomic<int64_t> hosts_started_{0};

  absl::Mutex mu_;
  std::vector<std::unique_ptr<Host>> idle_ ABSL_GUARDED_BY(mu_);
  int live_ ABSL_GUARDED_BY(mu_) = 0;  // hosts idle or in use
};

// The plugin host's main (rpgpe-worker --plugin-host --plugin P ...): loads
// `plugins` into EnvironmentRegistry::Global(), then serves requests on the
// socket `fd` until it closes. Returns the process's exit code.
int RunPluginHost(const std::vector<std::string>& plugins, int fd);

// Parses the host's arguments after --plugin-host ("--plugin PATH",
// repeated) and runs it on fd 3.
int PluginHostMain(int argc, char** argv);

}  // namespace rpgpe

#endif  // RPGPE_WORKER_PLUGIN_SANDBOX_H_
