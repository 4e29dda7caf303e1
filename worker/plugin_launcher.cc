#include "worker/plugin_launcher.h"

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <thread>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "worker/plugin_protocol.h"

extern char** environ;

namespace rpgpe {
namespace {

constexpr int kHostFd = plugin_protocol::kHostFd;

// `fd` moved above 3 when it is one of the fds the host gets (0-3), so that
// a dup2 onto it cannot clobber (or keep FD_CLOEXEC on) another.
int AboveHostFds(int fd) {
  if (fd > kHostFd) return fd;
  const int moved = ::fcntl(fd, F_DUPFD_CLOEXEC, kHostFd + 1);
  ::close(fd);
  return moved;
}

}  // namespace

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

absl::StatusOr<std::unique_ptr<PluginHostProcess>> PluginHostProcess::Start(
    const PluginHostConfig& config, const std::vector<std::string>& plugins, bool describe,
    PluginOutputLog* output) {
  int sockets[2], pipe[2];
  if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, sockets) != 0) {
    return absl::InternalError(absl::StrCat("plugin host: socketpair: ", std::strerror(errno)));
  }
  if (::pipe2(pipe, O_CLOEXEC) != 0) {
    ::close(sockets[0]);
    ::close(sockets[1]);
    return absl::InternalError(absl::StrCat("plugin host: pipe: ", std::strerror(errno)));
  }
  const int child_socket = AboveHostFds(sockets[1]);
  const int child_output = AboveHostFds(pipe[1]);
  std::vector<std::string> args = {config.binary};
  args.insert(args.end(), config.args.begin(), config.args.end());
  if (describe) args.push_back("--describe");
  args.push_back("--memory-limit-mb");
  args.push_back(absl::StrCat(config.memory_limit_mb));
  for (const std::string& p : plugins) {
    args.push_back("--plugin");
    args.push_back(p);
  }
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);

  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, child_socket, kHostFd);
  posix_spawn_file_actions_adddup2(&actions, child_output, STDOUT_FILENO);
  posix_spawn_file_actions_adddup2(&actions, child_output, STDERR_FILENO);
  posix_spawn_file_actions_addopen(&actions, STDIN_FILENO, "/dev/null", O_RDONLY, 0);
  posix_spawnattr_t attr;
  posix_spawnattr_init(&attr);
  // The daemon blocks its shutdown signals in every thread (sigwait): the
  // host starts with an empty mask and default dispositions.
  sigset_t empty, all;
  sigemptyset(&empty);
  sigfillset(&all);
  posix_spawnattr_setsigmask(&attr, &empty);
  posix_spawnattr_setsigdefault(&attr, &all);
  posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETSIGMASK | POSIX_SPAWN_SETSIGDEF);
  pid_t pid = -1;
  const int rc = ::posix_spawn(&pid, config.binary.c_str(), &actions, &attr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  posix_spawnattr_destroy(&attr);
  ::close(child_socket);
  ::close(child_output);
  if (rc != 0) {
    ::close(sockets[0]);
    ::close(pipe[0]);
    return absl::InternalError(
        absl::StrCat("plugin host: cannot start ", config.binary, ": ", std::strerror(rc)));
  }
  const int64_t output_id = output->Add(pipe[0], plugins.empty() ? "(none)" : plugins.front());
  return std::unique_ptr<PluginHostProcess>(
      new PluginHostProcess(pid, sockets[0], output, output_id));
}

PluginHostProcess::~PluginHostProcess() {
  ::close(socket_);
  if (!Reap(2000)) Stop();
}

bool PluginHostProcess::Reap(int wait_ms) {
  if (reaped_) return true;
  for (int waited = 0;; waited += 10) {
    const pid_t r = ::waitpid(pid_, &status_, wait_ms < 0 ? 0 : WNOHANG);
    if (r == pid_ || (r < 0 && errno != EINTR)) {
      reaped_ = true;
      output_->Retire(output_id_);
      return true;
    }
    if (r < 0 || wait_ms < 0) continue;  // EINTR
    if (waited >= wait_ms) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

void PluginHostProcess::Stop(int grace_ms) {
  if (reaped_) return;
  ::kill(pid_, SIGTERM);
  if (Reap(grace_ms)) return;
  ::kill(pid_, SIGKILL);
  Reap(-1);
}

}  // namespace rpgpe
