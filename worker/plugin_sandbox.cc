#include "worker/plugin_sandbox.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <iostream>
#include <thread>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "common/exit_codes.h"
#include "common/rollout.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "worker/chunk_evaluator.h"

extern char** environ;

namespace rpgpe {
namespace {

constexpr int kHostFd = 3;
constexpr uint32_t kMaxFrame = 256u << 20;
constexpr char kChunk = 'C', kStarted = 'S', kResult = 'R';

// How often a waiting Host::Run looks at batch.cancel.
constexpr std::chrono::milliseconds kCancelPoll{100};
// How long past its rollout budget a sample may keep running before the
// worker kills its host: the host's own check (RolloutRunner::Run reads the
// clock after each step) answers first for a slow step that returns, so the
// worker kills only a host whose step does not return.
constexpr std::chrono::milliseconds kBudgetGrace{1000};

// Writes all of `data`; false when the peer is gone. MSG_NOSIGNAL: a dead
// peer is an error, not a SIGPIPE.
bool SendAll(int fd, const char* data, size_t size) {
  while (size > 0) {
    const ssize_t n = ::send(fd, data, size, MSG_NOSIGNAL);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    data += n;
    size -= static_cast<size_t>(n);
  }
  return true;
}

bool ReadAll(int fd, char* data, size_t size) {
  while (size > 0) {
    const ssize_t n = ::read(fd, data, size);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    data += n;
    size -= static_cast<size_t>(n);
  }
  return true;
}

bool WriteFrame(int fd, char type, const std::string& payload) {
  std::string frame(5, '\0');
  const uint32_t size = static_cast<uint32_t>(payload.size());
  for (int b = 0; b < 4; ++b) frame[b] = static_cast<char>((size >> (8 * b)) & 0xffu);
  frame[4] = type;
  frame += payload;
  return SendAll(fd, frame.data(), frame.size());
}

// False on end of stream, a short read or an oversized frame.
bool ReadFrame(int fd, char* type, std::string* payload) {
  char header[5];
  if (!ReadAll(fd, header, sizeof header)) return false;
  uint32_t size = 0;
  for (int b = 0; b < 4; ++b)
    size |= static_cast<uint32_t>(static_cast<uint8_t>(header[b])) << (8 * b);
  if (size > kMaxFrame) return false;
  *type = header[4];
  payload->resize(size);
  return size == 0 || ReadAll(fd, payload->data(), size);
}

std::string EncodeIndex(int64_t index) {
  std::string out(8, '\0');
  const uint64_t v = static_cast<uint64_t>(index);
  for (int b = 0; b < 8; ++b) out[b] = static_cast<char>((v >> (8 * b)) & 0xffu);
  return out;
}

int64_t DecodeIndex(const std::string& s) {
  uint64_t v = 0;
  for (int b = 0; b < 8 && b < static_cast<int>(s.size()); ++b) {
    v |= static_cast<uint64_t>(static_cast<uint8_t>(s[b])) << (8 * b);
  }
  return static_cast<int64_t>(v);
}

// How a child ended, for messages: "killed by signal 6 (SIGABRT)" or
// "exited with status 3". Nothing process-specific (no pid), so that two
// workers meeting the same crash report the same message.
std::string DescribeWaitStatus(int status) {
  if (WIFSIGNALED(status)) {
    const int sig = WTERMSIG(status);
    const char* abbrev = ::sigabbrev_np(sig);
    return absl::StrCat("killed by signal ", sig,
                        abbrev != nullptr ? absl::StrCat(" (SIG", abbrev, ")") : std::string());
  }
  if (WIFEXITED(status)) return absl::StrCat("exited with status ", WEXITSTATUS(status));
  return absl::StrCat("ended with wait status ", status);
}

// The host's backend: RolloutRunner::EvaluateSample for each index in
// order, announcing each sample before it runs.
class ProgressBackend : public RolloutBackend {
 public:
  explicit ProgressBackend(int fd) : fd_(fd) {}

  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override {
    absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(*batch.problem);
    if (!runner.ok()) return runner.status();
    std::vector<RolloutResult> results;
    results.reserve(batch.end - batch.begin);
    for (int64_t i = batch.begin; i < batch.end; ++i) {
      if (!WriteFrame(fd_, kStarted, EncodeIndex(i))) {
        return absl::UnavailableError("the worker closed the plugin host's socket");
      }
      absl::StatusOr<RolloutResult> result =
          (*runner)->EvaluateSample(*batch.dist, batch.sampling, batch.kind, batch.iteration, i);
      if (!result.ok()) return result.status();
      results.push_back(*result);
    }
    return results;
  }

 private:
  const int fd_;
};

}  // namespace

// ------------------------------------------------------------------ host

int RunPluginHost(const std::vector<std::string>& plugins, int fd) {
  // Die with the worker; a closed socket ends the host too. (The death
  // signal follows the *thread* that spawned the host: hosts are spawned by
  // the backend's pool threads, which live as long as the backend.)
  ::prctl(PR_SET_PDEATHSIG, SIGKILL);
  ::signal(SIGPIPE, SIG_IGN);
  for (const std::string& path : plugins) {
    if (absl::Status s = LoadEnvironmentPlugin(path, &EnvironmentRegistry::Global()); !s.ok()) {
      std::cerr << "rpgpe plugin host: " << s.message() << std::endl;
      return kExitFailure;
    }
  }
  char type = 0;
  std::string payload;
  while (ReadFrame(fd, &type, &payload)) {
    if (type != kChunk) {
      std::cerr << "rpgpe plugin host: unexpected frame type " << static_cast<int>(type)
                << std::endl;
      return kExitFailure;
    }
    v1::ChunkRequest request;
    ChunkAnswer answer;
    if (!request.ParseFromString(payload)) {
      answer.results = absl::InternalError("plugin host: cannot parse the chunk request");
    } else {
      answer.chunk_id = request.chunk_id();
      absl::StatusOr<OwnedRolloutBatch> chunk = ChunkRequestFromProto(request);
      if (chunk.ok()) {
        answer.binding = chunk->binding();
        ProgressBackend backend(fd);
        answer.results = EvaluateChunk(&backend, *chunk, nullptr);
      } else {
        answer.results = chunk.status();
      }
    }
    if (!WriteFrame(fd, kResult, ChunkResultToProto(answer).SerializeAsString())) break;
  }
  return kExitOk;
}

int PluginHostMain(int argc, char** argv) {
  std::vector<std::string> plugins;
  for (int i = 2; i < argc; ++i) {
    if (std::strcmp(argv[i], "--plugin") == 0 && i + 1 < argc) {
      plugins.push_back(argv[++i]);
    } else {
      std::cerr << "rpgpe plugin host: unexpected argument '" << argv[i]
                << "' (this mode is started by rpgpe-worker itself)" << std::endl;
      return kExitUsage;
    }
  }
  return RunPluginHost(plugins, kHostFd);
}

// ---------------------------------------------------------------- worker

class PluginSandboxBackend::Host {
 public:
  static absl::StatusOr<std::unique_ptr<Host>> Spawn(const PluginSandboxOptions& options) {
    int fds[2];
    if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, fds) != 0) {
      return absl::InternalError(absl::StrCat("plugin host: socketpair: ", std::strerror(errno)));
    }
    int child = fds[1];
    if (child == kHostFd) {  // dup2 onto itself would keep FD_CLOEXEC
      child = ::fcntl(fds[1], F_DUPFD_CLOEXEC, 10);
      ::close(fds[1]);
    }
    std::vector<std::string> args = {options.host_binary};
    args.insert(args.end(), options.host_args.begin(), options.host_args.end());
    for (const std::string& p : options.plugins) {
      args.push_back("--plugin");
      args.push_back(p);
    }
    std::vector<char*> argv;
    for (std::string& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);

    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, child, kHostFd);
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    posix_spawnattr_t attr;
    posix_spawnattr_init(&attr);
    // The daemon blocks its shutdown signals in every thread (sigwait):
    // the host starts with an empty mask and default dispositions.
    sigset_t empty, all;
    sigemptyset(&empty);
    sigfillset(&all);
    posix_spawnattr_setsigmask(&attr, &empty);
    posix_spawnattr_setsigdefault(&attr, &all);
    posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETSIGMASK | POSIX_SPAWN_SETSIGDEF);
    pid_t pid = -1;
    const int rc =
        ::posix_spawn(&pid, options.host_binary.c_str(), &actions, &attr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&actions);
    posix_spawnattr_destroy(&attr);
    ::close(child);
    if (rc != 0) {
      ::close(fds[0]);
      return absl::InternalError(
          absl::StrCat("plugin host: cannot start ", options.host_binary, ": ", std::strerror(rc)));
    }
    return std::unique_ptr<Host>(new Host(pid, fds[0]));
  }

  ~Host() {
    ::close(fd_);  // a live host sees the end of its socket and exits
    if (!reaped_) {
      if (dead_) ::kill(pid_, SIGKILL);
      Reap(/*wait_ms=*/2000);
    }
  }

  bool dead() const { return dead_; }

  // Samples [lo, hi) of `batch` in this host. FailedPrecondition naming the
  // plugin, environment, iteration, sample and status when the host dies;
  // Cancelled when batch.cancel is set (the host is killed);
  // RolloutBudgetExceeded for the sample running when it has run
  // rollout_budget_ms + kBudgetGrace (the host is killed and reaped). A
  // sample starts at its 'S' frame, the first one when the request is sent.
  // *failed_index: the sample an error is about.
  absl::StatusOr<std::vector<RolloutResult>> Run(const RolloutBatch& batch, int64_t lo, int64_t hi,
                                                 const std::string& plugin, int64_t* failed_index) {
    using Clock = std::chrono::steady_clock;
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
      return absl::FailedPreconditionError(
          absl::StrCat("plugin ", plugin, ": environment '", batch.problem->env.name,
                       "' crashed the plugin host (", how, ") in iteration ", batch.iteration,
                       where, "; the worker goes on with a new host"));
    };
    const int64_t budget_ms = batch.problem->rollout_budget_ms;
    Clock::time_point started = Clock::now();  // of the sample running
    if (!WriteFrame(fd_, kChunk, ChunkRequestToProto(0, "", part).SerializeAsString())) {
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
      pollfd p{fd_, POLLIN, 0};
      const int ready = ::poll(&p, 1, static_cast<int>(wait.count()));
      if (batch.cancel != nullptr && batch.cancel->load()) {
        dead_ = true;  // it may be mid-rollout: it cannot be reused
        ::kill(pid_, SIGKILL);
        return absl::CancelledError("evaluation cancelled");
      }
      if (ready < 0 && errno == EINTR) continue;
      if (ready == 0) {  // a frame that is there is read first: the host's own answer wins
        if (budget_ms <= 0 || wait.count() > 0) continue;
        *failed_index = running >= 0 ? running : lo;
        Kill();
        return RolloutBudgetExceeded(batch.problem->env.name, batch.kind, batch.iteration,
                                     *failed_index, budget_ms);
      }
      char type = 0;
      std::string payload;
      if (!ReadFrame(fd_, &type, &payload)) return died(WaitForDeath());
      if (type == kStarted) {
        running = DecodeIndex(payload);
        started = Clock::now();
        continue;
      }
      if (type != kResult) {
        ::kill(pid_, SIGKILL);
        return died(absl::StrCat("sent an unknown frame type ", static_cast<int>(type)));
      }
      return ParseResult(payload, lo, hi, running, failed_index, died);
    }
  }

 private:
  Host(pid_t pid, int fd) : pid_(pid), fd_(fd) {}

  // The 'R' frame `payload` of samples [lo, hi): the host's results or its
  // error (passed through unchanged; *failed_index is then `running`, or lo
  // before any sample started). `died` makes the error of a bad frame.
  template <typename Died>
  absl::StatusOr<std::vector<RolloutResult>> ParseResult(const std::string& payload, int64_t lo,
                                                         int64_t hi, int64_t running,
                                                         int64_t* failed_index, Died& died) {
    v1::ChunkResult result;
    if (!result.ParseFromString(payload)) {
      ::kill(pid_, SIGKILL);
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

  // SIGKILL and reap a host that may be mid-rollout (it cannot be reused).
  void Kill() {
    dead_ = true;
    ::kill(pid_, SIGKILL);
    Reap(-1);
  }

  // The socket ended: the host is exiting (or has). Its status, or a
  // SIGKILL after a second when it lingers.
  std::string WaitForDeath() {
    dead_ = true;
    if (!Reap(1000)) {
      ::kill(pid_, SIGKILL);
      Reap(-1);
    }
    return DescribeWaitStatus(status_);
  }

  // waitpid, polling up to wait_ms (-1: blocking). True once reaped.
  bool Reap(int wait_ms) {
    if (reaped_) return true;
    if (wait_ms < 0) {
      while (::waitpid(pid_, &status_, 0) < 0 && errno == EINTR) {
      }
      reaped_ = true;
      return true;
    }
    for (int waited = 0;; waited += 10) {
      const pid_t r = ::waitpid(pid_, &status_, WNOHANG);
      if (r == pid_ || (r < 0 && errno != EINTR)) {
        reaped_ = true;
        return true;
      }
      if (waited >= wait_ms) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  }

  const pid_t pid_;
  const int fd_;
  bool dead_ = false;
  bool reaped_ = false;
  int status_ = 0;
};

PluginSandboxBackend::PluginSandboxBackend(PluginSandboxOptions options, RolloutBackend* in_process)
    : options_(std::move(options)), in_process_(in_process), pool_(std::max(1, options_.hosts)) {}

PluginSandboxBackend::~PluginSandboxBackend() {
  absl::MutexLock lock(&mu_);
  idle_.clear();
}

absl::StatusOr<std::unique_ptr<PluginSandboxBackend::Host>> PluginSandboxBackend::Acquire() {
  {
    absl::MutexLock lock(&mu_);
    auto available = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return !idle_.empty() || live_ < std::max(1, options_.hosts);
    };
    mu_.Await(absl::Condition(&available));
    if (!idle_.empty()) {
      std::unique_ptr<Host> host = std::move(idle_.back());
      idle_.pop_back();
      return host;
    }
    ++live_;
  }
  absl::StatusOr<std::unique_ptr<Host>> host = Host::Spawn(options_);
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
    absl::StatusOr<std::unique_ptr<Host>> host = Acquire();
    if (!host.ok()) {
      part = host.status();
    } else {
      part = (*host)->Run(batch, lo, hi, plugin->second, &index);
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
