// Crash isolation for plugin environments (common/env_plugin_loader.h): the
// worker runs no plugin code in its own process.
//
// rpgpe-worker runs plugin code only in child processes, *plugin hosts*: the
// worker binary itself re-executed (posix_spawn of /proc/self/exe, never a
// fork of the multithreaded gRPC process) with the hidden first argument
// --plugin-host (worker/plugin_host.h). The promises, each with the test that
// holds it to it (tests/plugin_faults_test.cc unless named otherwise):
//
// Loading. At start-up each --plugin is loaded, described and fingerprinted
// by a short-lived host of its own (worker/plugin_catalog.h), never by the
// worker. A crash there (the library's constructor, describe(), a probe
// rollout), a host that has not answered within --plugin-load-timeout-ms
// (default 10000), one that meets its memory limit or answers nonsense
// refuses that plugin: the worker logs "plugin PATH refused: <what
// happened>" and serves the other plugins and the built-in environments
// (PluginFaults.LoadTimeFaultsRefuseThePluginAndTheWorkerServesTheRest).
// The loader's own errors (no such file, not a plugin, a wrong ABI version,
// an invalid descriptor, a name taken) still stop the start-up with their
// messages (exit 2, or 1 for a missing file or a taken name:
// PluginFaults.TheLoadersOwnErrorsStillStopTheWorkerWithItsMessages).
//
// Chunks. Batches of plugin environments go to hosts that load only that
// environment's plugin (at most `hosts` alive, one per rollout thread; an
// idle host of another plugin makes way), split into contiguous parts. A
// plugin that crashes kills its host, not the worker: the worker answers
// the chunk with FAILED_PRECONDITION naming the plugin, the environment, the
// iteration, the sample that was running and the signal or exit status (and
// the hosts' memory limit, when there is one), and a new host takes the
// next chunk (tests/plugin_test.cc, tests/plugin_e2e_test.cc). Built-in
// environments run in process. The worker's registry holds the plugin
// environments' descriptors only: creating one in the worker's process is
// FailedPrecondition.
//
// Rollout budget (RolloutProblem::rollout_budget_ms, when > 0): a host
// checks it after each step itself (RolloutRunner::Run) and answers with
// RolloutBudgetExceeded, which the worker passes on unchanged. For a step
// that never returns, the worker times every sample it waits for, from its
// 'S' frame (the first sample from when the request is sent): a sample still
// running 1 s (the grace that lets the host's own check answer first) past
// its budget gets its host stopped (and reaped) and the chunk answered with
// exactly RolloutBudgetExceeded(environment, kind, iteration, that sample,
// budget), the error the host itself would have given; a new host takes the
// next chunk (tests/plugin_test.cc, tests/plugin_e2e_test.cc).
//
// Containment (worker/plugin_containment.h). Nothing a plugin starts (a
// fork() in step(), say) outlives its host, hence the worker: each host's
// processes live in a PID namespace of their own (a user and PID namespace
// without CAP_SYS_ADMIN), which the kernel empties when the host ends, on a
// crash, when the worker stops it, and when the worker dies, SIGKILL
// included (PR_SET_PDEATHSIG). Where namespaces are refused, the host's
// supervisor, a subreaper, kills its descendants in all of these cases but
// its own SIGKILL (PluginFaults.ChildrenOfAPluginDieWithTheWorker, both
// ways). The worker logs the containment in effect once at start-up.
//
// Memory (worker/plugin_host.h). Each host is limited to
// --plugin-memory-limit-mb MiB (default 4096; 0: no limit): RLIMIT_AS, or
// in an AddressSanitizer build its resident memory checked every 10 ms. A
// host that meets it dies (an allocation fails: SIGSEGV or SIGABRT as the
// plugin copes, or SIGKILL), its chunk fails as a crash does, naming the
// plugin and the limit, and a new host takes the next chunk
// (PluginFaults.AHostPastItsMemoryLimitFailsItsChunkNamingThePluginAndTheLimit).
//
// Output (worker/plugin_output.h). Hosts' stdout and stderr never reach the
// worker's: each host's go to a pipe the worker reads, and each line is
// logged as "plugin PATH: LINE", escaped (no control character, ANSI escape
// or ill-formed UTF-8 gets through, so a plugin cannot forge a log line and
// --log-format json stays one JSON object per line), cut at 1 KiB, at most
// 100 lines a second per host then one "suppressed N lines" line; the
// worker reads and drops a flood without blocking or growing
// (PluginFaults.AFloodOfOutputIsBoundedEscapedAttributedAndValidJson).
//
// Protocol: worker/plugin_protocol.h. A host evaluates one request at a time
// with worker/chunk_evaluator's EvaluateChunk (so its checks and results are
// exactly the in-process ones). It exits when the socket closes.
//
// Not promised: plugin code runs with the worker's user and privileges;
// this isolates faults, it is no security boundary against a plugin written
// to do harm.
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
#include "worker/plugin_launcher.h"
#include "worker/plugin_output.h"

namespace rpgpe {

struct PluginSandboxOptions {
  // How hosts are started (binary, arguments, memory limit).
  PluginHostConfig host;
  // Environment name -> the plugin it comes from (RegisterHostedEnvironments).
  // Batches of other environments go to the in-process backend.
  std::map<std::string, std::string> plugin_of_env;
  int hosts = 1;  // at most this many hosts alive (one per rollout thread), >= 1
  // Where the hosts' stdout and stderr go; null: a PluginOutputLog of the
  // backend's own (to spdlog). Outlives the backend.
  PluginOutputLog* output = nullptr;
};

class PluginSandboxBackend : public RolloutBackend {
 public:
  // `in_process` evaluates the built-in environments and outlives this.
  PluginSandboxBackend(PluginSandboxOptions options, RolloutBackend* in_process);
  ~PluginSandboxBackend() override;  // closes and reaps every host

  // Plugin environments: the batch split into at most `hosts` contiguous
  // parts, each run by a host of its plugin. Errors (lowest sample index
  // first): FailedPrecondition for a host that died (message as above) or
  // what the environment reported; ResourceExhausted (RolloutBudgetExceeded)
  // for a sample past its rollout budget (its host stopped 1 s past it, as
  // above); Cancelled once batch.cancel is set (the hosts running it are
  // stopped); Internal when no host can be started.
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override;

  // Hosts started so far (a crash makes the next chunk start one more).
  int64_t hosts_started() const { return hosts_started_.load(); }

 private:
  class Host;
  // An idle host of `plugin`, or a new one (stopping an idle host of another
  // plugin when `hosts` are alive); waits while all are busy.
  absl::StatusOr<std::unique_ptr<Host>> Acquire(const std::string& plugin);
  void Release(std::unique_ptr<Host> host);

  const PluginSandboxOptions options_;
  RolloutBackend* const in_process_;
  std::unique_ptr<PluginOutputLog> own_output_;  // when options_.output is null
  PluginOutputLog* const output_;
  ThreadPool pool_;
  std::atomic<int64_t> hosts_started_{0};

  absl::Mutex mu_;
  std::vector<std::unique_ptr<Host>> idle_ ABSL_GUARDED_BY(mu_);
  int live_ ABSL_GUARDED_BY(mu_) = 0;  // hosts idle or in use
};

}  // namespace rpgpe

#endif  // RPGPE_WORKER_PLUGIN_SANDBOX_H_
