// Test support: start the real rpgpe binaries as child processes on
// loopback with ephemeral ports, signal them, and run CLI commands.
#ifndef RPGPE_TESTS_SUPPORT_PROCESS_H_
#define RPGPE_TESTS_SUPPORT_PROCESS_H_

#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace rpgpe::testing {

// Directory of the built binaries ($RPGPE_BUILD_DIR/bin).
std::string BinDir();
// An environment plugin the build made: $RPGPE_BUILD_DIR/plugins/NAME.so.
std::string PluginPath(const std::string& name);
// A fresh empty directory under the test's temp dir.
std::string MakeTempDir(const std::string& prefix);

class ChildProcess {
 public:
  // Starts argv[0] (a path) with stdout and stderr appended to log_path.
  static std::unique_ptr<ChildProcess> Start(const std::vector<std::string>& argv,
                                             const std::string& log_path);
  ~ChildProcess();  // SIGKILLs and reaps it if still running

  pid_t pid() const { return pid_; }
  void Signal(int signal_number);
  // Waits for exit; returns the exit code, or 128 + signal when killed.
  int Wait();
  bool Exited();

 private:
  explicit ChildProcess(pid_t pid) : pid_(pid) {}
  pid_t pid_;
  bool reaped_ = false;
  int status_ = 0;
};

// A TCP port on 127.0.0.1 that nothing listened on a moment ago (bound, then closed).
int FreeLoopbackPort();

// Milliseconds of the steady clock since `start`.
int64_t MillisecondsSince(std::chrono::steady_clock::time_point start);

// Polls `path` until it holds a port number; -1 after timeout_ms.
int WaitForPortFile(const std::string& path, int timeout_ms);

struct CommandResult {
  int exit_code = -1;
  std::string out;  // stdout
  std::string err;  // stderr
};
// Runs a command to completion, capturing stdout and stderr.
CommandResult RunCommand(const std::vector<std::string>& argv);

// How many times slower the binaries run in this build than in the regular
// one: sanitized builds (RPGPE_SANITIZE=ON) run about this much slower, and
// tests that size their work to fit a wall-clock budget divide it by this.
#ifdef RPGPE_SANITIZED
inline constexpr int kBuildSlowdown = 4;
#else
inline constexpr int kBuildSlowdown = 1;
#endif

// The whole file ("" when it cannot be read).
std::string ReadFile(const std::string& path);

// A coordinator (port 0, database under `dir`) and its workers, started for
// real. Addresses are 127.0.0.1:PORT.
class Cluster {
 public:
  explicit Cluster(std::string dir, std::vector<std::string> coordinator_flags = {});
  ~Cluster();

  // Starts (or restarts) the coordinator on the same database; returns its
  // address ("" when it did not start: see coordinator_log()).
  std::string StartCoordinator();
  // Flags of the next StartCoordinator (a restart with other limits, say).
  void set_coordinator_flags(std::vector<std::string> flags) {
    coordinator_flags_ = std::move(flags);
  }
  // Fast heartbeats (200 ms, timeout 1500 ms) unless turned off before
  // StartCoordinator: then the coordinator's defaults.
  void set_fast_heartbeats(bool fast) { fast_heartbeats_ = fast; }
  pid_t coordinator_pid() const { return coordinator_ ? coordinator_->pid() : -1; }
  pid_t worker_pid(int index) const;
  std::string coordinator_log() const;
  std::string worker_log(int index) const;
  void KillCoordinator(int signal_number);
  // Starts one worker (it dials the coordinator: WaitForWorkers to know it
  // joined), named test-worker-INDEX, with `extra_flags`; returns its index.
  // `binary` is the executable in BinDir() (a test's own worker, say).
  int StartWorker(int threads = 1, const std::vector<std::string>& extra_flags = {},
                  const std::string& binary = "rpgpe-worker");
  void KillWorker(int index, int signal_number);
  // Waits until the coordinator lists `count` workers (false on timeout).
  bool WaitForWorkers(int count, int timeout_ms);

  // `rpgpe ARGS... --coordinator address()`, run to completion.
  CommandResult Cli(std::vector<std::string> args) const;

  const std::string& address() const { return address_; }
  const std::string& dir() const { return dir_; }
  std::string db() const { return dir_ + "/jobs.db"; }

 private:
  std::string dir_;
  std::vector<std::string> coordinator_flags_;
  std::unique_ptr<ChildProcess> coordinator_;
  std::vector<std::unique_ptr<ChildProcess>> workers_;
  std::string address_;
  int coordinator_starts_ = 0;
  int fixed_port_ = 0;
  bool fast_heartbeats_ = true;
};

}  // namespace rpgpe::testing

#endif  // RPGPE_TESTS_SUPPORT_PROCESS_H_
