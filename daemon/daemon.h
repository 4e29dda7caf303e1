// Start-up shared by the daemons (rpgpe-coordinator, rpgpe-worker): the
// flags every daemon has and their checks, logging (gRPC's own log lines
// included), termination signals, the gRPC servers (the main one and an
// optional plaintext health-only one), the port file and the --insecure
// warning. A daemon's main stays a list of its own parts:
//
//   CLI::App app{"rpgpe-foo: ..."};
//   DaemonOptions daemon{.name = "foo", .listen = "127.0.0.1:50051"};
//   AddDaemonFlags(&app, &daemon);
//   ...the daemon's own flags...
//   if (std::optional<int> code = ParseDaemonFlags(app, argc, argv)) return *code;
//   if (absl::Status s = PrepareDaemon(&daemon); !s.ok()) return ExitForStartupError(s);
//   FooService service(...);
//   absl::StatusOr<std::unique_ptr<DaemonServers>> servers = StartServers(daemon, {&service});
//   if (!servers.ok()) return ExitForStartupError(servers.status());
//   WaitForTerminationSignal();
//   (*servers)->Shutdown(...);
//
// Exit codes (common/exit_codes.h): 0 after a clean shutdown, 1 when it
// cannot run (cannot listen, cannot open its store, ...), 2 for bad flags
// (parse errors included; CLI11's own codes are not used).
#ifndef RPGPE_DAEMON_DAEMON_H_
#define RPGPE_DAEMON_DAEMON_H_

#include <grpcpp/grpcpp.h>
#include <spdlog/formatter.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/exit_codes.h"
#include "daemon/metrics.h"
#include "daemon/metrics_http.h"
#include "transport/transport.h"

namespace rpgpe {

struct DaemonOptions {
  std::string name;    // "coordinator", "worker": the log lines' tag
  std::string listen;  // --listen HOST:PORT; "" = no main server (and no flag)
  bool has_listen_flag = true;
  std::string port_file;  // --port-file: the bound main (or health) port, once serving
  std::string log_level = "info";
  std::string log_format = "text";  // "text" or "json" (one object per line)
  std::string health_listen;        // --health-listen HOST:PORT, plaintext health service only
  std::string metrics_listen;       // --metrics-listen HOST:PORT: Prometheus /metrics over HTTP
  std::string metrics_port_file;    // --metrics-port-file: its bound port, once serving
  int max_message_mb = 64;
  TransportOptions transport;  // resolved by PrepareDaemon
};

// Adds --listen (when options->has_listen_flag), --port-file, --log-level,
// --log-format, --health-listen, --metrics-listen, --metrics-port-file,
// --max-message-mb, the transport flags and --version.
void AddDaemonFlags(CLI::App* app, DaemonOptions* options);

// Parses argv. nullopt: go on. Otherwise the process should exit with the
// returned code: 0 after --help or --version (printed), kExitUsage
// after a parse error (printed with a hint to --help).
std::optional<int> ParseDaemonFlags(CLI::App& app, int argc, const char* const* argv);

// Resolves the transport (token, PEM files; InvalidArgument naming the
// flag), checks --listen and --metrics-listen (FailedPrecondition: see
// CheckListenAddress, CheckMetricsListen), then sets up the process: logging at --log-level with
// the daemon's tag (gRPC's log lines routed through it), SIGTERM/SIGINT/SIGHUP
// blocked for sigwait (daemon/signals.h), abseil's mutex deadlock detection off,
// and logs the version and the --insecure warning where it applies.
absl::Status PrepareDaemon(DaemonOptions* options);

// ParseDaemonFlags, then `validate` (the daemon's own checks of its flags;
// may be empty), then PrepareDaemon. nullopt: go on; otherwise the exit code
// (after printing the error).
std::optional<int> InitDaemon(CLI::App& app, int argc, const char* const* argv,
                              DaemonOptions* options,
                              const std::function<absl::Status()>& validate = {});

// Prints "error: <message>" to stderr and returns the exit code for a
// start-up failure: kExitUsage for InvalidArgument and
// FailedPrecondition (the flags are wrong), else kExitFailure.
int ExitForStartupError(const absl::Status& status);

// The servers of a running daemon.
class DaemonServers {
 public:
  ~DaemonServers();  // Shutdown(now)

  int port() const { return port_; }  // bound port of --listen (0: none)
  int health_port() const { return health_port_; }
  int metrics_port() const { return metrics_ ? metrics_->port() : 0; }
  grpc::Server* server() const { return server_.get(); }

  // Sets grpc.health.v1.Health's answer for `service` ("" is the server as
  // a whole) on the main server and the health-only one. Every service
  // starts SERVING; a name no server registers is answered too once set.
  void SetServingStatus(const std::string& service, bool serving);

  // Stops accepting calls and waits for those in flight up to `deadline`.
  void Shutdown(std::chrono::system_clock::time_point deadline);

 private:
  friend absl::StatusOr<std::unique_ptr<DaemonServers>> StartServers(
      const DaemonOptions& options, const std::vector<grpc::Service*>& services,
      const metrics::Registry* metrics);
  DaemonServers() = default;

  std::unique_ptr<MetricsServer> metrics_;

  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<grpc::Server> health_server_;
  int port_ = 0;
  int health_port_ = 0;
};

// Starts the main server on options.listen with `services` (TLS, token and
// message size from the transport; gRPC health and reflection enabled), and
// the health-only server on options.health_listen when set, and /metrics
// (rendering `metrics`, which must outlive the servers) on
// options.metrics_listen when set; then writes the port file (the main
// port, or the health port for a daemon without a main server) and the
// metrics port file. Unavailable naming the address when a port cannot be
// bound.
absl::StatusOr<std::unique_ptr<DaemonServers>> StartServers(
    const DaemonOptions& options, const std::vector<grpc::Service*>& services,
    const metrics::Registry* metrics = nullptr);

// Blocks until SIGTERM, SIGINT or SIGHUP, logs it, then runs `shutdown`
// (the daemon's own parts first) and stops `servers`, giving calls in flight
// `grace`. Returns kExitOk.
int ServeUntilSignal(DaemonServers& servers, const std::function<void()>& shutdown,
                     std::chrono::milliseconds grace);

// The formatter of --log-format json: one object per line,
// {"time":"2026-12-17T15:04:05.123+00:00","level":"info","daemon":NAME,
//  "pid":N,"message":"..."}; the message is escaped as a JSON string body
// (quotes, backslashes and control characters; bytes >= 0x80 are copied,
// so UTF-8 stays UTF-8).
std::unique_ptr<spdlog::formatter> NewJsonLogFormatter(const std::string& daemon_name);

// "HOST" of "HOST:PORT" (IPv6 brackets kept).
std::string HostOf(const std::string& address);

// This machine's host name ("" when unknown).
std::string Hostname();

}  // namespace rpgpe

#endif  // RPGPE_DAEMON_DAEMON_H_
