#include "worker/plugin_containment.h"

#include <dirent.h>
#include <fcntl.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/exit_codes.h"
#include "worker/plugin_protocol.h"

namespace rpgpe {
namespace {

sigset_t SupervisedSignals() {
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, SIGCHLD);
  sigaddset(&set, SIGTERM);
  return set;
}

// True when the worker's end of the host socket is closed (it is gone).
bool WorkerGone() {
  pollfd p{plugin_protocol::kHostFd, POLLIN, 0};
  return ::poll(&p, 1, 0) > 0 && (p.revents & (POLLHUP | POLLERR)) != 0;
}

// The supervisor's and init's copies of the server's fds: closed (0-2 onto
// /dev/null), so that the worker sees the end of the socket and of the
// output pipe when the server and what it started are gone.
void ReleaseHostFds() {
  const int null = ::open("/dev/null", O_RDWR | O_CLOEXEC);
  for (int fd = 0; fd <= 2; ++fd) {
    if (null >= 0) ::dup2(null, fd);
  }
  if (null > 2) ::close(null);
  ::close(plugin_protocol::kHostFd);
}

bool WriteWhole(const char* path, const std::string& text) {
  std::ofstream out(path);
  out << text;
  out.close();
  return !out.fail();
}

// In a new user namespace: map the host's uid and gid onto themselves, so
// that it keeps its identity (and file access) inside.
void MapOwnIds(uid_t uid, gid_t gid) {
  WriteWhole("/proc/self/setgroups", "deny");
  WriteWhole("/proc/self/uid_map", absl::StrCat(uid, " ", uid, " 1\n"));
  WriteWhole("/proc/self/gid_map", absl::StrCat(gid, " ", gid, " 1\n"));
}

// The live children of this process, from /proc (each one's parent field).
std::vector<pid_t> Children() {
  std::vector<pid_t> children;
  const pid_t self = ::getpid();
  DIR* proc = ::opendir("/proc");
  if (proc == nullptr) return children;
  while (const dirent* entry = ::readdir(proc)) {
    char* end = nullptr;
    const long pid = std::strtol(entry->d_name, &end, 10);
    if (pid <= 0 || *end != '\0') continue;
    std::ifstream in(absl::StrCat("/proc/", pid, "/stat"));
    std::string stat;
    if (!std::getline(in, stat)) continue;
    const size_t close = stat.rfind(')');  // the name may hold spaces and parentheses
    if (close == std::string::npos) continue;
    char state = 0;
    long ppid = 0;
    if (std::sscanf(stat.c_str() + close + 1, " %c %ld", &state, &ppid) == 2 && ppid == self) {
      children.push_back(static_cast<pid_t>(pid));
    }
  }
  ::closedir(proc);
  return children;
}

// SIGKILLs every child (orphaned descendants become children: this process
// is a subreaper) and reaps, until no child is left. `child`'s status goes
// to *status when it is reaped here.
void KillAndReapAll(pid_t child, int* status, bool* reaped) {
  for (int round = 0; round < 1'000'000; ++round) {
    for (const pid_t p : Children()) ::kill(p, SIGKILL);
    int st = 0;
    const pid_t r = ::waitpid(-1, &st, 0);
    if (r < 0 && errno == EINTR) continue;
    if (r < 0) return;  // ECHILD: none left
    if (r == child) {
      *status = st;
      *reaped = true;
    }
  }
}

// Ends this process with `status` as its own wait status.
[[noreturn]] void ExitLike(int status) {
  if (WIFSIGNALED(status)) {
    const int sig = WTERMSIG(status);
    const rlimit no_core{0, 0};
    ::setrlimit(RLIMIT_CORE, &no_core);
    ::signal(sig, SIG_DFL);
    sigset_t set;
    sigemptyset(&set);
    sigaddset(&set, sig);
    ::sigprocmask(SIG_UNBLOCK, &set, nullptr);
    ::raise(sig);
    ::_exit(128 + sig);
  }
  ::_exit(WIFEXITED(status) ? WEXITSTATUS(status) : kExitFailure);
}

// The supervisor's loop: waits for `child` (the server, or init when
// `status_fd` >= 0: init then reports the server's status on it) or
// SIGTERM, then kills and reaps everything below and exits like the server.
[[noreturn]] void Supervise(pid_t child, int status_fd) {
  ReleaseHostFds();
  const sigset_t set = SupervisedSignals();
  int child_status = 0;
  bool reaped = false, terminated = false;
  while (!reaped && !terminated) {
    siginfo_t info;
    const int sig = ::sigwaitinfo(&set, &info);
    if (sig == SIGTERM) {
      terminated = true;
      ::kill(child, SIGKILL);
    } else if (sig == SIGCHLD) {
      int st = 0;
      for (pid_t r; (r = ::waitpid(-1, &st, WNOHANG)) > 0;) {
        if (r == child) {
          child_status = st;
          reaped = true;
        }
      }
    }
  }
  KillAndReapAll(child, &child_status, &reaped);
  if (terminated) ExitLike(SIGKILL);  // the wait status of a SIGKILLed process
  int server_status = child_status;
  if (status_fd >= 0 && ::read(status_fd, &server_status, sizeof server_status) !=
                            static_cast<ssize_t>(sizeof server_status)) {
    server_status = SIGKILL;  // init was killed before it could say
  }
  ExitLike(server_status);
}

// In a new process: it dies with its parent and starts with an empty mask.
void BecomeChildOf(pid_t parent) {
  ::prctl(PR_SET_PDEATHSIG, SIGKILL);
  if (::getppid() != parent) ::_exit(kExitFailure);  // the parent died before prctl
  sigset_t empty;
  sigemptyset(&empty);
  ::sigprocmask(SIG_SETMASK, &empty, nullptr);
}

// PID 1 of the namespace. Returns in the server it forks; itself reaps
// every process of the namespace until the server ends, writes the server's
// wait status to `status_fd` and exits, which ends every process left in
// the namespace. `life_fd` hangs up once the supervisor is gone.
void RunInit(int life_fd, int status_fd) {
  ::prctl(PR_SET_PDEATHSIG, SIGKILL);
  pollfd life{life_fd, POLLIN, 0};
  if (::poll(&life, 1, 0) > 0) ::_exit(kExitFailure);  // the supervisor died before prctl
  ::close(life_fd);
  const pid_t server = ::fork();
  if (server < 0) ::_exit(kExitFailure);
  if (server == 0) {
    ::close(status_fd);
    BecomeChildOf(1);
    return;
  }
  ::prctl(PR_SET_NAME, "rpgpe-host-init");
  ReleaseHostFds();
  int status = SIGKILL;
  while (true) {
    int st = 0;
    const pid_t r = ::waitpid(-1, &st, 0);
    if (r < 0 && errno == EINTR) continue;
    if (r < 0) break;
    if (r == server) {
      status = st;
      break;
    }
  }
  if (::write(status_fd, &status, sizeof status) < 0) {
    // The supervisor is gone: nobody to tell.
  }
  ::_exit(0);
}

}  // namespace

std::string ContainPluginHost() {
  const sigset_t set = SupervisedSignals();
  ::sigprocmask(SIG_BLOCK, &set, nullptr);
  ::prctl(PR_SET_PDEATHSIG, SIGTERM);
  if (WorkerGone()) ::_exit(kExitFailure);
  ::prctl(PR_SET_CHILD_SUBREAPER, 1);
  const pid_t supervisor = ::getpid();

  const char* forced = std::getenv("RPGPE_PLUGIN_CONTAINMENT");
  const bool subreaper_only = forced != nullptr && std::strcmp(forced, "subreaper") == 0;
  constexpr const char* kSubreaper =
      ": a subreaper supervisor kills what each host started when the host ends; a plugin that "
      "kills its host's supervisor can leave processes behind";
  std::string description;
  bool namespaced = false;
  if (subreaper_only) {
    description = absl::StrCat("no PID namespace (RPGPE_PLUGIN_CONTAINMENT=subreaper)", kSubreaper);
  } else if (::unshare(CLONE_NEWPID) == 0) {
    namespaced = true;
    description = "a PID namespace per host";
  } else {
    const int alone = errno;
    const uid_t uid = ::getuid();
    const gid_t gid = ::getgid();
    if (::unshare(CLONE_NEWUSER | CLONE_NEWPID) == 0) {
      namespaced = true;
      MapOwnIds(uid, gid);
      description = absl::StrCat(
          "a user and PID namespace per host (a PID namespace alone: ", std::strerror(alone), ")");
    } else {
      description = absl::StrCat("no PID namespace (unshare: ", std::strerror(alone),
                                 "; with a "
                                 "user namespace: ",
                                 std::strerror(errno), ")", kSubreaper);
    }
  }

  // A change of credentials (the user namespace) clears the death signal.
  ::prctl(PR_SET_PDEATHSIG, SIGTERM);
  if (WorkerGone()) ::_exit(kExitFailure);

  if (!namespaced) {
    const pid_t server = ::fork();
    if (server < 0) {
      std::perror("rpgpe plugin host: fork");
      ::_exit(kExitFailure);
    }
    if (server == 0) {
      BecomeChildOf(supervisor);
      return description;
    }
    Supervise(server, -1);
  }
  int life[2], status[2];
  if (::pipe2(life, O_CLOEXEC) != 0 || ::pipe2(status, O_CLOEXEC) != 0) {
    std::perror("rpgpe plugin host: pipe");
    ::_exit(kExitFailure);
  }
  const pid_t init = ::fork();
  if (init < 0) {
    std::perror("rpgpe plugin host: fork");
    ::_exit(kExitFailure);
  }
  if (init == 0) {
    ::close(life[1]);
    ::close(status[0]);
    RunInit(life[0], status[1]);
    return description;  // in the server
  }
  ::close(life[0]);  // life[1] stays open as long as the supervisor lives
  ::close(status[1]);
  Supervise(init, status[0]);
}

}  // namespace rpgpe
