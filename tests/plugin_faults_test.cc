// The worker's plugin hosts (worker/plugin_sandbox.h) against a plugin with
// a fault for each of their promises (tests/support/evil_plugin.c), on the
// real binaries: a coordinator and rpgpe-workers loading the evil plugin
// beside the cart-pole example. Each fault leaves the worker up and serving
// the rest, and each test ends with a healthy job (cart-pole) trained
// through the same workers whose history equals `rpgpe local`'s bit for bit:
//   * a crash in the plugin's constructor, describe() or probe rollouts, a
//     describe() that never returns: the plugin is refused at start-up,
//     with the reason;
//   * fork() in step(): the spinning child is gone once the worker stops,
//     and once it is SIGKILLed, in a PID namespace and as a subreaper;
//   * allocation without bound: the host dies at its memory limit and the
//     chunk's error names the plugin and the limit;
//   * two million lines of ANSI escapes and forged JSON log lines: the log
//     gets a bounded number of escaped lines attributed to the plugin, and
//     with --log-format json every line of it is one JSON object.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace plugin_faults_test {
namespace {

using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::PluginPath;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::testing::HasSubstr;
using ::testing::Not;

constexpr int kJobTimeoutMs = 240'000;
#ifdef RPGPE_SANITIZED
constexpr bool kSanitized = true;
#else
constexpr bool kSanitized = false;
#endif

std::string Evil() { return PluginPath("evil_plugin"); }

std::vector<std::string> BothPlugins() {
  return {"--plugin", PluginPath("cartpole"), "--plugin", Evil()};
}

// The healthy job every test ends with.
const std::vector<std::string>& CartPoleFlags() {
  static const std::vector<std::string> flags = {"--env",     "cartpole", "--iterations",    "3",
                                                 "--samples", "8",        "--horizon",       "60",
                                                 "--seed",    "13",       "--test-episodes", "2"};
  return flags;
}

// `rpgpe local --plugin cartpole.so` of CartPoleFlags(): the reference.
std::vector<nlohmann::json> CartPoleTrace(const std::string& dir) {
  std::vector<std::string> flags = {"--plugin", PluginPath("cartpole")};
  flags.insert(flags.end(), CartPoleFlags().begin(), CartPoleFlags().end());
  return ::rpgpe::testing::LocalTrace(flags, dir, "cartpole");
}

// Trains CartPoleFlags() through `cluster`'s workers; its history must be
// `trace`.
void ExpectCartPoleEqualsLocal(const Cluster& cluster, const std::vector<nlohmann::json>& trace) {
  ASSERT_EQ(trace.size(), 3u);
  const std::string id = Submit(cluster.address(), CartPoleFlags());
  ASSERT_FALSE(id.empty());
  auto stub = Connect(cluster.address());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, kJobTimeoutMs);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
}

// A job on the evil environment with `params` (--env-param NAME=VALUE
// each); its final state.
v1::Job RunEvilJob(const Cluster& cluster, const std::vector<std::string>& params, int samples,
                   const std::vector<std::string>& extra_flags = {}) {
  std::vector<std::string> flags = {
      "--env",           "evil", "--iterations", "1", "--samples", std::to_string(samples),
      "--test-episodes", "0",    "--seed",       "4"};
  flags.insert(flags.end(), extra_flags.begin(), extra_flags.end());
  for (const std::string& p : params) {
    flags.push_back("--env-param");
    flags.push_back(p);
  }
  const std::string id = Submit(cluster.address(), flags);
  EXPECT_FALSE(id.empty());
  auto stub = Connect(cluster.address());
  return WaitForState(stub.get(), id, IsFinal, kJobTimeoutMs);
}

// Sets an environment variable for the processes started while it lives.
class ScopedVariable {
 public:
  ScopedVariable(const char* name, const std::string& value) : name_(name) {
    if (value.empty()) {
      ::unsetenv(name);
    } else {
      ::setenv(name, value.c_str(), 1);
    }
  }
  ~ScopedVariable() { ::unsetenv(name_); }

 private:
  const char* const name_;
};

// "PID (COMM) STATE PPID ..." of /proc/PID/stat: its state and parent
// ('\0' when there is no such process).
char ProcessState(pid_t pid, pid_t* ppid = nullptr) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string stat;
  if (!std::getline(in, stat)) return '\0';
  const size_t close = stat.rfind(')');
  if (close == std::string::npos) return '\0';
  std::istringstream rest(stat.substr(close + 1));
  char state = 0;
  pid_t parent = -1;
  rest >> state >> parent;
  if (ppid != nullptr) *ppid = parent;
  return state;
}

// Running or sleeping, not a zombie (a zombie has ended; who reaps it is
// up to the machine's init).
bool Alive(pid_t pid) {
  const char state = ProcessState(pid);
  return state != '\0' && state != 'Z' && state != 'X';
}

// Every process whose parent is `parent`.
std::vector<pid_t> ChildrenOf(pid_t parent) {
  std::vector<pid_t> children;
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator("/proc", ec)) {
    const std::string name = entry.path().filename().string();
    if (name.find_first_not_of("0123456789") != std::string::npos) continue;
    pid_t ppid = -1;
    const pid_t pid = std::stoi(name);
    if (ProcessState(pid, &ppid) != '\0' && ppid == parent) children.push_back(pid);
  }
  return children;
}

// The pids the evil plugin's children wrote to `path`, waiting up to 10 s
// for at least one.
std::vector<pid_t> SpinnerPids(const std::string& path) {
  std::vector<pid_t> pids;
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (pids.empty() && std::chrono::steady_clock::now() < end) {
    std::ifstream in(path);
    for (pid_t pid; in >> pid;) pids.push_back(pid);
    if (pids.empty()) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return pids;
}

// Waits up to 10 s until none of `pids` is alive; those still alive.
std::vector<pid_t> Survivors(const std::vector<pid_t>& pids) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  std::vector<pid_t> alive;
  do {
    alive.clear();
    for (pid_t pid : pids) {
      if (Alive(pid)) alive.push_back(pid);
    }
    if (alive.empty()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  } while (std::chrono::steady_clock::now() < end);
  return alive;
}

// Waits up to 60 s for `text` in worker `index`'s log.
bool WaitForWorkerLog(const Cluster& cluster, int index, const std::string& text) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (std::chrono::steady_clock::now() < end) {
    if (cluster.worker_log(index).find(text) != std::string::npos) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

// Four workers, each meeting another fault of the evil plugin while
// loading it (a crash in its constructor, in describe(), a describe() that
// never returns, a crash in the probe rollouts): each refuses the plugin
// (saying why), offers the rest, and the four together train cart-pole as
// `rpgpe local` does.
TEST(PluginFaults, LoadTimeFaultsRefuseThePluginAndTheWorkerServesTheRest) {
  const std::string dir = MakeTempDir("rpgpe-plugin-load-faults");
  const std::vector<nlohmann::json> trace = CartPoleTrace(dir);
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
  const std::vector<std::string> faults = {"crash_constructor", "crash_describe", "hang_describe",
                                           "crash_step"};
  // The hanging plugin's worker waits this long for it (and cart-pole's
  // host, started beside it, has as long); the others the default 10 s.
  const std::string timeout_ms = std::to_string(2000 * ::rpgpe::testing::kBuildSlowdown);
  for (const std::string& fault : faults) {
    ScopedVariable load("RPGPE_EVIL_LOAD", fault);
    std::vector<std::string> flags = BothPlugins();
    if (fault == "hang_describe")
      flags.insert(flags.end(), {"--plugin-load-timeout-ms", timeout_ms});
    cluster.StartWorker(1, flags);
  }
  ASSERT_TRUE(cluster.WaitForWorkers(4, 60'000)) << cluster.worker_log(2);
  for (int w = 0; w < 4; ++w) {
    SCOPED_TRACE(faults[w]);
    const std::string log = cluster.worker_log(w);
    const std::string refused = "plugin " + Evil() + " refused: ";
    // Sanitized, the null write is AddressSanitizer's report and abort.
    const std::string crashed =
        refused + (kSanitized ? "its host " : "its host was killed by signal 11 (SIGSEGV) ");
    if (w < 2) {
      EXPECT_THAT(log, HasSubstr(crashed));
      EXPECT_THAT(log, HasSubstr("while loading it (its constructors or describe())"));
    } else if (w == 3) {
      EXPECT_THAT(log, HasSubstr(crashed));
      EXPECT_THAT(log, HasSubstr("while running its probe rollouts (the fingerprint, at the "
                                 "default parameters)"));
    } else {
      EXPECT_THAT(log,
                  HasSubstr(refused + "it did not load and describe itself within " + timeout_ms +
                            " ms (--plugin-load-timeout-ms); its host was stopped"));
    }
    EXPECT_THAT(log, HasSubstr("; the worker serves the other environments"));
    EXPECT_THAT(log, HasSubstr("offers cartpole 1 (p1:"));
    EXPECT_THAT(log, Not(HasSubstr("offers evil")));
    EXPECT_EQ(::kill(cluster.worker_pid(w), 0), 0) << "the worker must be up";
    EXPECT_THAT(ChildrenOf(cluster.worker_pid(w)), ::testing::IsEmpty())
        << "every describing host is reaped";
  }
  ExpectCartPoleEqualsLocal(cluster, trace);
}

// fork() in step(): the child spins while holding the host's socket and
// pipe. A worker stopped (SIGTERM) and a worker SIGKILLed each leave none of
// their hosts' children behind: in a PID namespace, and as a subreaper
// (RPGPE_PLUGIN_CONTAINMENT=subreaper, where namespaces are refused).
class ChildrenOfAPluginDieWithTheWorker : public ::testing::TestWithParam<std::string> {};

TEST_P(ChildrenOfAPluginDieWithTheWorker, OnAStopAndOnASigkill) {
  const bool subreaper = GetParam() == "subreaper";
  const std::string dir = MakeTempDir("rpgpe-plugin-fork");
  const std::vector<nlohmann::json> trace = CartPoleTrace(dir);
  ScopedVariable containment("RPGPE_PLUGIN_CONTAINMENT", GetParam());
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
  for (int w = 0; w < 2; ++w) {
    SCOPED_TRACE(w == 0 ? "stopped" : "SIGKILLed");
    const std::string pid_file = dir + "/spinners." + std::to_string(w);
    {
      ScopedVariable pids("RPGPE_EVIL_PID_FILE", pid_file);
      cluster.StartWorker(2, BothPlugins());
    }
    ASSERT_TRUE(WaitForWorkerLog(cluster, w, "joined coordinator")) << cluster.worker_log(w);
    EXPECT_THAT(cluster.worker_log(w),
                HasSubstr(subreaper ? "plugin hosts: no PID namespace (RPGPE_PLUGIN_CONTAINMENT="
                                      "subreaper): a subreaper supervisor kills"
                                    : "plugin hosts: a PID namespace per host"));
    const v1::Job job = RunEvilJob(cluster, {"mode=1"}, 4);
    ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
    const std::vector<pid_t> spinners = SpinnerPids(pid_file);
    ASSERT_FALSE(spinners.empty()) << "the plugin should have forked";
    for (pid_t pid : spinners) EXPECT_TRUE(Alive(pid)) << pid << " should spin until the end";
    ExpectCartPoleEqualsLocal(cluster, trace);
    if (w == 0) {
      cluster.KillWorker(0, SIGTERM);
    } else {
      cluster.KillWorker(1, SIGKILL);
    }
    EXPECT_THAT(Survivors(spinners), ::testing::IsEmpty()) << "the plugin's children outlived it";
  }
}

INSTANTIATE_TEST_SUITE_P(PluginFaults, ChildrenOfAPluginDieWithTheWorker,
                         ::testing::Values("", "subreaper"),
                         [](const ::testing::TestParamInfo<std::string>& info) {
                           return info.param.empty() ? std::string("InAPidNamespace")
                                                     : std::string("AsASubreaper");
                         });

// A step() that allocates without bound kills its host at the memory limit;
// the chunk fails naming the plugin and the limit, on both workers, which
// fails the job; both workers go on with new hosts.
TEST(PluginFaults, AHostPastItsMemoryLimitFailsItsChunkNamingThePluginAndTheLimit) {
  const std::string dir = MakeTempDir("rpgpe-plugin-memory");
  const std::vector<nlohmann::json> trace = CartPoleTrace(dir);
  // A sanitized host takes more resident memory of its own (AddressSanitizer
  // keeps up to 256 MiB of freed memory in quarantine).
  const std::string limit = kSanitized ? "1024" : "256";
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
  std::vector<std::string> flags = BothPlugins();
  flags.insert(flags.end(), {"--plugin-memory-limit-mb", limit});
  for (int w = 0; w < 2; ++w) cluster.StartWorker(1, flags);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 60'000));
  EXPECT_THAT(cluster.worker_log(0), HasSubstr(kSanitized ? "resident memory limited to " + limit
                                                          : "address space limited to " + limit +
                                                                " MiB per host (RLIMIT_AS)"));
  // The memory limit, not the rollout budget (10.5 s at T = 5), must end the step: a sanitized
  // host touching 1 GiB on a loaded machine has taken longer than the budget (a fresh-clone run
  // of the suite, the sanitizer pass beside the Python suite), so the budget is a minute here.
  const v1::Job job = RunEvilJob(cluster, {"mode=2"}, 2, {"--rollout-budget-ms", "60000"});
  ASSERT_EQ(job.state(), v1::JOB_STATE_FAILED);
  EXPECT_THAT(job.error(), HasSubstr("plugin " + Evil() +
                                     ": environment 'evil' crashed the "
                                     "plugin host (killed by signal "));
  EXPECT_THAT(job.error(), HasSubstr("(plugin hosts have a memory limit of " + limit +
                                     " MiB: --plugin-memory-limit-mb)"));
  if (kSanitized) {
    EXPECT_THAT(cluster.worker_log(0) + cluster.worker_log(1),
                HasSubstr("past the memory limit of " + limit + " MiB"));
  } else {
    EXPECT_THAT(job.error(), HasSubstr("(killed by signal 11 (SIGSEGV))"));
  }
  for (int w = 0; w < 2; ++w) EXPECT_EQ(::kill(cluster.worker_pid(w), 0), 0);
  ExpectCartPoleEqualsLocal(cluster, trace);
}

// A plugin that writes two million hostile lines (and a few while it
// loads) to a worker logging JSON: every line of the worker's log is one
// JSON object of the worker's, the plugin's lines among them escaped,
// attributed, cut and rate-limited; the worker neither blocks nor grows.
TEST(PluginFaults, AFloodOfOutputIsBoundedEscapedAttributedAndValidJson) {
  const std::string dir = MakeTempDir("rpgpe-plugin-flood");
  const std::vector<nlohmann::json> trace = CartPoleTrace(dir);
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
  {
    ScopedVariable chatty("RPGPE_EVIL_LOAD", "chatty");
    std::vector<std::string> flags = BothPlugins();
    flags.insert(flags.end(), {"--log-format", "json"});
    cluster.StartWorker(1, flags);  // one host: one flood of 2 x 1000000 lines
  }
  ASSERT_TRUE(cluster.WaitForWorkers(1, 60'000));
  // A minute of rollout budget, not the 10.5 s default: a sanitized host writing 2 x 1000000
  // lines beside the rest of the sanitizer pass has taken longer (a fresh-clone run).
  const v1::Job job = RunEvilJob(cluster, {"mode=3"}, 2, {"--rollout-budget-ms", "60000"});
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectCartPoleEqualsLocal(cluster, trace);
  std::ifstream status("/proc/" + std::to_string(cluster.worker_pid(0)) + "/status");
  int64_t peak_kb = -1;
  for (std::string line; std::getline(status, line);) {
    if (line.rfind("VmHWM:", 0) == 0) peak_kb = std::stoll(line.substr(6));
  }
  cluster.KillWorker(0, SIGTERM);  // every line written

  const std::string prefix = "plugin " + Evil() + ": ";
  int lines = 0, plugin_lines = 0;
  bool forged_line = false, suppressed = false, truncated = false;
  std::istringstream log(cluster.worker_log(0));
  for (std::string line; std::getline(log, line);) {
    ++lines;
    nlohmann::json entry;
    ASSERT_NO_THROW(entry = nlohmann::json::parse(line)) << "line " << lines << ": " << line;
    EXPECT_EQ(entry.at("daemon"), "worker") << line;
    EXPECT_EQ(entry.at("pid"), cluster.worker_pid(0)) << line;
    EXPECT_NE(entry.at("level"), "critical") << "a forged line got through: " << line;
    const std::string message = entry.at("message").get<std::string>();
    if (message.rfind(prefix, 0) != 0) continue;
    ++plugin_lines;
    EXPECT_EQ(message.find('\x1b'), std::string::npos) << message;
    EXPECT_EQ(message.find('\r'), std::string::npos) << message;
    forged_line = forged_line || message.find(
                                     "\\x1b[31mevil line 0\\x1b[0m\\x0d bad byte \\xff "
                                     "{\"time\":\"2000-01-01") != std::string::npos;
    suppressed = suppressed || message.find("(suppressed ") != std::string::npos;
    truncated = truncated || message.find("[truncated: 100000 bytes]") != std::string::npos;
    EXPECT_LE(message.size(), prefix.size() + 1024 + 64) << "a line past its bound";
  }
  EXPECT_TRUE(forged_line) << "the plugin's lines, escaped, are in the log";
  EXPECT_TRUE(suppressed);
  EXPECT_TRUE(truncated);
  // 2 x 1000000 lines in: at most 100 a second (with a count each) out.
  EXPECT_GT(plugin_lines, 3);
  EXPECT_LT(lines, 5000);
  if (!kSanitized) {
    EXPECT_LT(peak_kb, 256 * 1024) << "the worker's resident memory peaked there";
  }
}

// The plugin flags' values outside their ranges stop the worker at once
// (exit 2) naming the flag and what it accepts.
TEST(PluginFaults, PluginFlagsOutOfRangeAreRefusedNamingTheFlagAndTheRange) {
  struct Case {
    std::vector<std::string> flags;
    std::string message;
  };
  const std::vector<Case> cases = {
      {{"--plugin-load-timeout-ms", "99"},
       "--plugin-load-timeout-ms: must be in [100, 600000] (milliseconds), got 99"},
      {{"--plugin-load-timeout-ms", "600001"}, "--plugin-load-timeout-ms: must be in [100, "},
      {{"--plugin-memory-limit-mb", "63"},
       "--plugin-memory-limit-mb: must be 0 (no limit) or in [64, 1048576] (MiB), got 63"},
      {{"--plugin-memory-limit-mb", "-1"}, "--plugin-memory-limit-mb: must be 0 (no limit) or "},
  };
  for (const Case& c : cases) {
    std::vector<std::string> argv = {::rpgpe::testing::BinDir() + "/rpgpe-worker", "--coordinator",
                                     "127.0.0.1:1"};
    argv.insert(argv.end(), c.flags.begin(), c.flags.end());
    const ::rpgpe::testing::CommandResult r = ::rpgpe::testing::RunCommand(argv);
    EXPECT_EQ(r.exit_code, 2) << c.flags[0] << " " << c.flags[1] << ": " << r.err;
    EXPECT_THAT(r.err, HasSubstr(c.message));
  }
}

// What the loader diagnoses (in the host that describes the plugin) still
// stops the worker at start with the loader's message: a configuration to
// fix, not a fault to ride out.
TEST(PluginFaults, TheLoadersOwnErrorsStillStopTheWorkerWithItsMessages) {
  struct Case {
    std::vector<std::string> plugins;
    int exit_code;
    std::string message;
  };
  const std::vector<Case> cases = {
      {{"/nonexistent/env.so"}, 1, "error: plugin /nonexistent/env.so: no such file"},
      {{PluginPath("wrong_abi_plugin")},
       2,
       "built for plugin ABI version 99, but this rpgpe speaks version 1 to 2"},
      {{PluginPath("not_a_plugin")}, 2, "does not export rpgpe_env_plugin_v1"},
      {{PluginPath("bad_descriptor_plugin")},
       2,
       "params.gain: the default is outside its own range"},
      {{PluginPath("cartpole"), PluginPath("cartpole")},
       1,
       "environment 'cartpole' is already registered (built in, or by another plugin)"},
  };
  for (const Case& c : cases) {
    std::vector<std::string> argv = {::rpgpe::testing::BinDir() + "/rpgpe-worker", "--coordinator",
                                     "127.0.0.1:1"};
    for (const std::string& p : c.plugins) argv.insert(argv.end(), {"--plugin", p});
    const ::rpgpe::testing::CommandResult r = ::rpgpe::testing::RunCommand(argv);
    EXPECT_EQ(r.exit_code, c.exit_code) << c.plugins.back() << ": " << r.err;
    EXPECT_THAT(r.err, HasSubstr(c.message));
  }
}

}  // namespace
}  // namespace plugin_faults_test
}  // namespace rpgpe
