#include "worker/plugin_sandbox.h"

#include <poll.h>
#include <signal.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "common/rollout.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "worker/plugin_protocol.h"

namespace rpgpe {
namespace {

namespace protocol = plugin_protocol;
using Clock = std::chrono::steady_clock;

// How often a waiting Host::Run looks at batch.cancel (and whether the host
// is still alive).
constexpr std::chrono::milliseconds kCancelPoll{100};
// How long past its rollout budget a sample may keep running before the
// worker stops its host: the host's own check (RolloutRunner::Run reads the
// clock after each step) answers first for a slow step that returns, so the
// worker stops only a host whose step does not return.
constexpr std::chrono::milliseconds kBudgetGrace{1000};
// How long the rest of a frame may take once its first byte is there.
constexpr std::chrono::seconds kFrameTime{10};

}  // namespace

class PluginSandboxBackend::Host {
 public:
  static absl::StatusOr<std::unique_ptr<Host>> Spawn(const PluginSandboxOptions& options,
                                                     const std::string& plugin,
                                                     PluginOutputLog* output) {
    absl::StatusOr<std::unique_ptr<PluginHostProcess>> process =
        PluginHostProcess::Start(options.host, {plugin}, /*describe=*/false, output);
    if (!process.ok()) return process.status();
    return std::unique_ptr<Host>(
        new Host(*std::move(process), plugin, options.host.memory_limit_mb));
  }

  const std::string& plugin() const { return plugin_; }
  bool dead() const { return dead_; }

  // Samples [lo, hi) of `batch` in this host. FailedPrecondition naming the
  // plugin, environment, iteration, sample and status when the host dies;
  // Cancelled when batch.cancel is set (the host is stopped);
  // RolloutBudgetExceeded for the sample running when it has run
  // rollout_budget_ms + kBudgetGrace (the host is stopped and reaped). A
  // sample starts at its 'S' frame, the first one when the request is sent.
  // *failed_index: the sample an error is about.
  absl::StatusOr<std::vector<RolloutResult>> Run(const RolloutBatch& batch, int64_t lo, int64_t hi,
                                                 int64_t* failed_index) {
    RolloutBatch part = batch;
    part.begin = lo;
    part.end = hi;
    *failed_index = lo;
    int64_t running = -1;  // the sample started last
    const auto died = [&](const std::string& how) {
      dead_ = true;
      const std::string where =
          running >= 0
              ? absl::StrCat(" at ", batch.kind == SampleKind::kTest ? "test " : "", "sample ",
                             running)
              : absl::StrCat(" while creating the environment, before ",
                             batch.kind == SampleKind::kTest ? "test " : "", "sample ", lo);
      if (running >= 0) *failed_index = running;
      const std::string limit =
          memory_limit_mb_ > 0 ? absl::StrCat(" (plugin hosts have a memory limit of ",
                                              memory_limit_mb_, " MiB: --plugin-memory-limit-mb)")
                               : std::string();
      return absl::FailedPreconditionError(
          absl::StrCat("plugin ", plugin_, ": environment '", batch.problem->env.name,
                       "' crashed the plugin host (", how, ") in iteration ", batch.iteration,
                       where, "; the worker goes on with a new host", limit));
    };
    const int fd = process_->socket();
    const int64_t budget_ms = batch.problem->rollout_budget_ms;
    Clock::time_point started = Clock::now();  // of the sample running
    if (!protocol::WriteFrame(fd, protocol::kChunk,
                              ChunkRequestToProto(0, "", part).SerializeAsString())) {
      return died(WaitForDeath());
    }
    while (true) {
      std::chrono::milliseconds wait = kCancelPoll;
      if (budget_ms > 0) {
        const Clock::duration left =
            started + std::chrono::milliseconds(budget_ms) + kBudgetGrace - Clock::now();
        wait = std::clamp(std::chrono::ceil<std::chrono::milliseconds>(left),
                          std::chrono::milliseconds(0), kCancelPoll);
      }
      pollfd p{fd, POLLIN, 0};
      const int ready = ::poll(&p, 1, static_cast<int>(wait.count()));
      if (batch.cancel != nullptr && batch.cancel->load()) {
        dead_ = true;                      // it may be mid-rollout: it cannot be reused
        ::kill(process_->pid(), SIGTERM);  // reaped by ~PluginHostProcess
        return absl::CancelledError("evaluation cancelled");
      }
      if (ready < 0 && errno == EINTR) continue;
      if (ready == 0) {  // a frame that is there is read first: the host's own answer wins
        // Ended, though what it started may still hold the socket open.
        if (process_->Reap(0)) return died(DescribeWaitStatus(process_->status()));
        if (budget_ms <= 0 || wait.count() > 0) continue;
        *failed_index = running >= 0 ? running : lo;
        dead_ = true;
        process_->Stop();
        return RolloutBudgetExceeded(batch.problem->env.name, batch.kind, batch.iteration,
                                     *failed_index, budget_ms);
      }
      char type = 0;
      std::string payload;
      const protocol::ReadOutcome read =
          protocol::ReadFrameBefore(fd, Clock::now() + kFrameTime, &type, &payload);
      if (read == protocol::ReadOutcome::kEnd) return died(WaitForDeath());
      if (read == protocol::ReadOutcome::kTimeout) {
        process_->Stop();
        return died("sent an incomplete frame");
      }
      if (type == protocol::kStarted) {
        running = protocol::DecodeIndex(payload);
        started = Clock::now();
        continue;
      }
      if (type != protocol::kResult) {
        process_->Stop();
        return died(absl::StrCat("sent an unknown frame type ", static_cast<int>(type)));
      }
      return ParseResult(payload, lo, hi, running, failed_index, died);
    }
  }

 private:
  Host(std::unique_ptr<PluginHostProcess> process, std::string plugin, int64_t memory_limit_mb)
      : process_(std::move(process)),
        plugin_(std::move(plugin)),
        memory_limit_mb_(memory_limit_mb) {}

  // The 'R' frame `payload` of samples [lo, hi): the host's results or its
  // error (passed through unchanged; *failed_index is then `running`, or lo
  // before any sample started). `died` makes the error of a bad frame.
  template <typename Died>
  absl::StatusOr<std::vector<RolloutResult>> ParseResult(const std::string& payload, int64_t lo,
                                                         int64_t hi, int64_t running,
                                                         int64_t* failed_index, Died& died) {
    v1::ChunkResult result;
    if (!result.ParseFromString(payload)) {
      process_->Stop();
      return died("sent a result that does not parse");
    }
    absl::StatusOr<ChunkAnswer> answer = ChunkResultFromProto(result);
    if (!answer.ok()) return answer.status();
    if (!answer->results.ok()) *failed_index = running >= 0 ? running : lo;
    if (answer->results.ok() && static_cast<int64_t>(answer->results->size()) != hi - lo) {
      return absl::InternalError(absl::StrCat("plugin host: ", answer->results->size(),
                                              " results for ", hi - lo, " samples"));
    }
    return std::move(answer->results);
  }

  // The socket ended: the host is exiting (or has). Its status, after a
  // stop when it lingers past a second.
  std::string WaitForDeath() {
    dead_ = true;
    if (!process_->Reap(1000)) process_->Stop();
    return DescribeWaitStatus(process_->status());
  }

  const std::unique_ptr<PluginHostProcess> process_;
  const std::string plugin_;
  const int64_t memory_limit_mb_;
  bool dead_ = false;
};

PluginSandboxBackend::PluginSandboxBackend(PluginSandboxOptions options, RolloutBackend* in_process)
    : options_(std::move(options)),
      in_process_(in_process),
      own_output_(options_.output == nullptr ? std::make_unique<PluginOutputLog>() : nullptr),
      output_(options_.output != nullptr ? options_.output : own_output_.get()),
      // Never on the caller's thread: a host's supervisor dies with the
      // thread that spawned it (PR_SET_PDEATHSIG), and hosts are reused.
      pool_(std::max(1, options_.hosts), /*single_runs_on_caller=*/false) {}

PluginSandboxBackend::~PluginSandboxBackend() {
  std::vector<std::unique_ptr<Host>> idle;
  {
    absl::MutexLock lock(&mu_);
    idle.swap(idle_);
  }
  idle.clear();  // each closed and reaped
}

absl::StatusOr<std::unique_ptr<PluginSandboxBackend::Host>> PluginSandboxBackend::Acquire(
    const std::string& plugin) {
  std::unique_ptr<Host> evicted;
  {
    absl::MutexLock lock(&mu_);
    const int most = std::max(1, options_.hosts);
    auto available = [this, most]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return !idle_.empty() || live_ < most;
    };
    mu_.Await(absl::Condition(&available));
    for (auto it = idle_.begin(); it != idle_.end(); ++it) {
      if ((*it)->plugin() == plugin) {
        std::unique_ptr<Host> host = std::move(*it);
        idle_.erase(it);
        return host;
      }
    }
    if (live_ >= most) {  // an idle host of another plugin makes way
      evicted = std::move(idle_.front());
      idle_.erase(idle_.begin());
      --live_;
    }
    ++live_;
  }
  evicted.reset();  // closed and reaped outside the lock
  absl::StatusOr<std::unique_ptr<Host>> host = Host::Spawn(options_, plugin, output_);
  if (!host.ok()) {
    absl::MutexLock lock(&mu_);
    --live_;
    return host.status();
  }
  ++hosts_started_;
  return host;
}

void PluginSandboxBackend::Release(std::unique_ptr<Host> host) {
  if (host->dead()) {
    host.reset();  // reaped outside the lock
    absl::MutexLock lock(&mu_);
    --live_;
    return;
  }
  absl::MutexLock lock(&mu_);
  idle_.push_back(std::move(host));
}

absl::StatusOr<std::vector<RolloutResult>> PluginSandboxBackend::Evaluate(
    const RolloutBatch& batch) {
  if (batch.problem == nullptr || batch.dist == nullptr) {
    return absl::InvalidArgumentError("batch: problem and dist must be set");
  }
  const auto plugin = options_.plugin_of_env.find(batch.problem->env.name);
  if (plugin == options_.plugin_of_env.end()) return in_process_->Evaluate(batch);
  if (batch.begin < 0 || batch.end < batch.begin) {
    return absl::InvalidArgumentError(
        absl::StrCat("batch: need 0 <= begin <= end, got [", batch.begin, ", ", batch.end, ")"));
  }
  std::vector<RolloutResult> results(batch.end - batch.begin);
  // The failure with the lowest sample index, as InProcessBackend.
  absl::Mutex failure_mu;
  int64_t failure_index = batch.end;
  absl::Status failure;
  pool_.ParallelFor(batch.begin, batch.end, [&](int64_t lo, int64_t hi) {
    int64_t index = lo;
    absl::StatusOr<std::vector<RolloutResult>> part;
    absl::StatusOr<std::unique_ptr<Host>> host = Acquire(plugin->second);
    if (!host.ok()) {
      part = host.status();
    } else {
      part = (*host)->Run(batch, lo, hi, &index);
      Release(*std::move(host));
    }
    if (part.ok()) {
      std::copy(part->begin(), part->end(), results.begin() + (lo - batch.begin));
      return;
    }
    absl::MutexLock lock(&failure_mu);
    if (index < failure_index || failure.ok()) {
      failure_index = index;
      failure = part.status();
    }
  });
  if (!failure.ok()) return failure;
  return results;
}

}  // namespace rpgpe
