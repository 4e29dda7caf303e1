#include "worker/plugin_host.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/resource.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "common/exit_codes.h"
#include "common/rollout.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "worker/chunk_evaluator.h"
#include "worker/plugin_containment.h"
#include "worker/plugin_protocol.h"

namespace rpgpe {
namespace {

namespace protocol = plugin_protocol;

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
      if (!protocol::WriteFrame(fd_, protocol::kStarted, protocol::EncodeIndex(i))) {
        return absl::UnavailableError("the worker closed the plugin host's socket");
      }
      absl::StatusOr<RolloutResult> result = (*runner)->EvaluateSample(
          *batch.dist, batch.sampling, batch.kind, batch.iteration, i, batch.normalizer);
      if (!result.ok()) return result.status();
      results.push_back(*result);
    }
    return results;
  }

 private:
  const int fd_;
};

// Resident bytes of this process (/proc/self/statm), or -1.
int64_t ResidentBytes() {
  const int fd = ::open("/proc/self/statm", O_RDONLY | O_CLOEXEC);
  if (fd < 0) return -1;
  char text[128];
  const ssize_t n = ::read(fd, text, sizeof text - 1);
  ::close(fd);
  if (n <= 0) return -1;
  text[n] = '\0';
  long long size = 0, resident = 0;
  if (std::sscanf(text, "%lld %lld", &size, &resident) != 2) return -1;
  return resident * static_cast<int64_t>(::sysconf(_SC_PAGESIZE));
}

// The AddressSanitizer build's limit: a thread that SIGKILLs this process
// once its resident memory passes `mb` MiB.
void WatchResidentMemory(int64_t mb) {
  std::thread([mb] {
    while (true) {
      const int64_t resident = ResidentBytes();
      if (resident > (mb << 20)) {
        std::fprintf(stderr,
                     "rpgpe plugin host: %lld MiB resident, past the memory limit of %lld MiB "
                     "(--plugin-memory-limit-mb): killing the host\n",
                     static_cast<long long>(resident >> 20), static_cast<long long>(mb));
        ::kill(::getpid(), SIGKILL);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  }).detach();
}

// Applies the memory limit; says what it did, for the worker's log.
std::string LimitMemory(int64_t mb) {
  if (mb <= 0) return "no memory limit";
  if constexpr (kAddressSanitizerBuild) {
    WatchResidentMemory(mb);
    return absl::StrCat("resident memory limited to ", mb,
                        " MiB per host, checked every 10 ms (an AddressSanitizer build, where "
                        "RLIMIT_AS would refuse its shadow memory; children of a plugin are not "
                        "limited)");
  }
  const rlim_t bytes = static_cast<rlim_t>(mb) << 20;
  const rlimit limit{bytes, bytes};
  if (::setrlimit(RLIMIT_AS, &limit) != 0) {
    return absl::StrCat("memory limit not applied: setrlimit(RLIMIT_AS): ", std::strerror(errno));
  }
  return absl::StrCat("address space limited to ", mb, " MiB per host (RLIMIT_AS)");
}

// --describe: the frames of plugin_protocol.h, then exit 0.
int Describe(const std::string& plugin, int fd, const std::string& hello) {
  if (!protocol::WriteFrame(fd, protocol::kHello, hello)) return kExitFailure;
  std::string name;
  if (absl::Status s = LoadEnvironmentPlugin(plugin, &EnvironmentRegistry::Global(), &name);
      !s.ok()) {
    protocol::WriteFrame(fd, protocol::kError, protocol::EncodeStatus(s));
    return kExitOk;
  }
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(name);
  if (!info.ok()) {
    protocol::WriteFrame(fd, protocol::kError, protocol::EncodeStatus(info.status()));
    return kExitOk;
  }
  if (!protocol::WriteFrame(fd, protocol::kLoaded,
                            EnvironmentInfoToProto(*info).SerializeAsString())) {
    return kExitFailure;
  }
  absl::StatusOr<std::string> fingerprint = EnvironmentFingerprint(name);
  if (!fingerprint.ok()) {
    protocol::WriteFrame(fd, protocol::kError, protocol::EncodeStatus(fingerprint.status()));
    return kExitOk;
  }
  protocol::WriteFrame(fd, protocol::kFingerprint, *fingerprint);
  return kExitOk;
}

// Serves chunk requests until the socket closes.
int Serve(const std::vector<std::string>& plugins, int fd) {
  for (const std::string& path : plugins) {
    if (absl::Status s = LoadEnvironmentPlugin(path, &EnvironmentRegistry::Global()); !s.ok()) {
      std::cerr << "rpgpe plugin host: " << s.message() << std::endl;
      return kExitFailure;
    }
  }
  char type = 0;
  std::string payload;
  while (protocol::ReadFrame(fd, &type, &payload)) {
    if (type != protocol::kChunk) {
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
    if (!protocol::WriteFrame(fd, protocol::kResult,
                              ChunkResultToProto(answer).SerializeAsString())) {
      break;
    }
  }
  return kExitOk;
}

}  // namespace

int PluginHostMain(int argc, char** argv) {
  std::vector<std::string> plugins;
  bool describe = false;
  int64_t memory_limit_mb = 0;
  for (int i = 2; i < argc; ++i) {
    if (std::strcmp(argv[i], "--plugin") == 0 && i + 1 < argc) {
      plugins.push_back(argv[++i]);
    } else if (std::strcmp(argv[i], "--describe") == 0) {
      describe = true;
    } else if (std::strcmp(argv[i], "--memory-limit-mb") == 0 && i + 1 < argc &&
               absl::SimpleAtoi(argv[i + 1], &memory_limit_mb) && memory_limit_mb >= 0) {
      ++i;
    } else {
      std::cerr << "rpgpe plugin host: unexpected argument '" << argv[i]
                << "' (this mode is started by rpgpe-worker itself)" << std::endl;
      return kExitUsage;
    }
  }
  if (describe && plugins.size() != 1) {
    std::cerr << "rpgpe plugin host: --describe takes exactly one --plugin" << std::endl;
    return kExitUsage;
  }
  const std::string containment = ContainPluginHost();
  // The server process from here on.
  ::signal(SIGPIPE, SIG_IGN);
  const std::string limit = LimitMemory(memory_limit_mb);
  if (describe)
    return Describe(plugins[0], protocol::kHostFd, absl::StrCat(containment, "; ", limit));
  return Serve(plugins, protocol::kHostFd);
}

}  // namespace rpgpe
