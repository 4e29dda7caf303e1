#include "tests/support/process.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <grpcpp/grpcpp.h>
#include <netinet/in.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <thread>

#include "gtest/gtest.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

extern char** environ;

namespace rpgpe::testing {

std::string BinDir() {
  const char* build = std::getenv("RPGPE_BUILD_DIR");
  return std::string(build != nullptr ? build : ".") + "/bin";
}

std::string PluginPath(const std::string& name) {
  const char* build = std::getenv("RPGPE_BUILD_DIR");
  return std::string(build != nullptr ? build : ".") + "/plugins/" + name + ".so";
}

std::string MakeTempDir(const std::string& prefix) {
  const char* base = std::getenv("TEST_TMPDIR");
  std::string tmpl = std::string(base != nullptr ? base : "/tmp") + "/" + prefix + "-XXXXXX";
  std::vector<char> buffer(tmpl.begin(), tmpl.end());
  buffer.push_back('\0');
  char* dir = mkdtemp(buffer.data());
  return dir != nullptr ? std::string(dir) : std::string();
}

std::unique_ptr<ChildProcess> ChildProcess::Start(const std::vector<std::string>& argv,
                                                  const std::string& log_path) {
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, log_path.c_str(),
                                   O_WRONLY | O_CREAT | O_APPEND, 0644);
  posix_spawn_file_actions_adddup2(&actions, STDOUT_FILENO, STDERR_FILENO);
  posix_spawn_file_actions_addopen(&actions, STDIN_FILENO, "/dev/null", O_RDONLY, 0);
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  pid_t pid = 0;
  const int rc = posix_spawn(&pid, argv[0].c_str(), &actions, nullptr, args.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) return nullptr;
  return std::unique_ptr<ChildProcess>(new ChildProcess(pid));
}

ChildProcess::~ChildProcess() {
  if (!reaped_) {
    kill(pid_, SIGKILL);
    Wait();
  }
}

void ChildProcess::Signal(int signal_number) {
  if (!reaped_) kill(pid_, signal_number);
}

int ChildProcess::Wait() {
  if (!reaped_) {
    while (waitpid(pid_, &status_, 0) < 0 && errno == EINTR) {
    }
    reaped_ = true;
  }
  if (WIFEXITED(status_)) return WEXITSTATUS(status_);
  if (WIFSIGNALED(status_)) return 128 + WTERMSIG(status_);
  return -1;
}

bool ChildProcess::Exited() {
  if (reaped_) return true;
  const pid_t r = waitpid(pid_, &status_, WNOHANG);
  if (r == pid_) reaped_ = true;
  return reaped_;
}

int WaitForPortFile(const std::string& path, int timeout_ms) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (std::chrono::steady_clock::now() < end) {
    std::ifstream in(path);
    int port = 0;
    if (in >> port && port > 0) return port;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return -1;
}

CommandResult RunCommand(const std::vector<std::string>& argv) {
  CommandResult result;
  int out_pipe[2], err_pipe[2];
  if (pipe(out_pipe) != 0 || pipe(err_pipe) != 0) return result;
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, out_pipe[1], STDOUT_FILENO);
  posix_spawn_file_actions_adddup2(&actions, err_pipe[1], STDERR_FILENO);
  posix_spawn_file_actions_addclose(&actions, out_pipe[0]);
  posix_spawn_file_actions_addclose(&actions, err_pipe[0]);
  posix_spawn_file_actions_addopen(&actions, STDIN_FILENO, "/dev/null", O_RDONLY, 0);
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  pid_t pid = 0;
  const int rc = posix_spawn(&pid, argv[0].c_str(), &actions, nullptr, args.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  close(out_pipe[1]);
  close(err_pipe[1]);
  if (rc != 0) {
    close(out_pipe[0]);
    close(err_pipe[0]);
    result.err = "cannot start " + argv[0];
    return result;
  }
  // Drain stderr on a thread so neither pipe can fill up and block the child.
  std::thread err_reader([&] {
    char buffer[4096];
    ssize_t n;
    while ((n = read(err_pipe[0], buffer, sizeof(buffer))) > 0) result.err.append(buffer, n);
  });
  char buffer[4096];
  ssize_t n;
  while ((n = read(out_pipe[0], buffer, sizeof(buffer))) > 0) result.out.append(buffer, n);
  err_reader.join();
  close(out_pipe[0]);
  close(err_pipe[0]);
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return result;
}

Cluster::Cluster(std::string dir, std::vector<std::string> coordinator_flags)
    : dir_(std::move(dir)), coordinator_flags_(std::move(coordinator_flags)) {}

Cluster::~Cluster() {
  for (auto& w : workers_) {
    if (w) w->Signal(SIGKILL);
  }
  if (coordinator_) coordinator_->Signal(SIGKILL);
}

std::string Cluster::StartCoordinator() {
  const std::string port_file =
      dir_ + "/coordinator." + std::to_string(++coordinator_starts_) + ".port";
  // A restarted coordinator keeps its port, so workers find it again.
  std::vector<std::string> argv = {BinDir() + "/rpgpe-coordinator",
                                   "--listen",
                                   "127.0.0.1:" + std::to_string(fixed_port_),
                                   "--db",
                                   db(),
                                   "--port-file",
                                   port_file};
  if (fast_heartbeats_) {
    argv.insert(argv.end(), {"--heartbeat-interval-ms", "200", "--heartbeat-timeout-ms", "1500"});
  }
  argv.insert(argv.end(), coordinator_flags_.begin(), coordinator_flags_.end());
  coordinator_ = ChildProcess::Start(argv, dir_ + "/coordinator.log");
  const int port = WaitForPortFile(port_file, 20000);
  if (port <= 0) return "";
  fixed_port_ = port;
  address_ = "127.0.0.1:" + std::to_string(port);
  return address_;
}

void Cluster::KillCoordinator(int signal_number) {
  if (!coordinator_) return;
  coordinator_->Signal(signal_number);
  coordinator_->Wait();
}

int Cluster::StartWorker(int threads, const std::vector<std::string>& extra_flags,
                         const std::string& binary) {
  const int index = static_cast<int>(workers_.size());
  std::vector<std::string> argv = {BinDir() + "/" + binary,
                                   "--coordinator",
                                   address_,
                                   "--threads",
                                   std::to_string(threads),
                                   "--name",
                                   "test-worker-" + std::to_string(index)};
  argv.insert(argv.end(), extra_flags.begin(), extra_flags.end());
  workers_.push_back(ChildProcess::Start(argv, dir_ + "/worker." + std::to_string(index) + ".log"));
  return index;
}

void Cluster::KillWorker(int index, int signal_number) {
  if (index < 0 || index >= static_cast<int>(workers_.size()) || !workers_[index]) return;
  workers_[index]->Signal(signal_number);
  workers_[index]->Wait();
}

bool Cluster::WaitForWorkers(int count, int timeout_ms) {
  auto stub =
      v1::Coordinator::NewStub(grpc::CreateChannel(address_, grpc::InsecureChannelCredentials()));
  const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (std::chrono::steady_clock::now() < end) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(2));
    v1::ListWorkersResponse response;
    if (stub->ListWorkers(&context, v1::ListWorkersRequest(), &response).ok() &&
        response.workers_size() == count) {
      return true;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

}  // namespace rpgpe::testing

namespace rpgpe::testing {

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

pid_t Cluster::worker_pid(int index) const {
  if (index < 0 || index >= static_cast<int>(workers_.size()) || !workers_[index]) return -1;
  return workers_[index]->pid();
}

std::string Cluster::coordinator_log() const { return ReadFile(dir_ + "/coordinator.log"); }

std::string Cluster::worker_log(int index) const {
  return ReadFile(dir_ + "/worker." + std::to_string(index) + ".log");
}

int FreeLoopbackPort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  EXPECT_EQ(bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)), 0);
  socklen_t len = sizeof(addr);
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  close(fd);
  return ntohs(addr.sin_port);
}

int64_t MillisecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now() -
                                                               start)
      .count();
}

CommandResult Cluster::Cli(std::vector<std::string> args) const {
  args.insert(args.begin(), BinDir() + "/rpgpe");
  args.push_back("--coordinator");
  args.push_back(address_);
  return RunCommand(args);
}

}  // namespace rpgpe::testing
