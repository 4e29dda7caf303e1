#include "daemon/daemon.h"

#include <grpc/support/log.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/health_check_service_interface.h>
#include <spdlog/pattern_formatter.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <string_view>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "common/text.h"
#include "common/version.h"
#include "daemon/signals.h"
#include "transport/transport_flags.h"

namespace rpgpe {
namespace {

// gRPC's own log lines (connection errors, GOAWAYs, ...) through spdlog, so
// that they carry the daemon's tag, level and format instead of going raw
// onto stderr.
void GrpcLogToSpdlog(gpr_log_func_args* args) {
  const spdlog::level::level_enum level =
      args->severity == GPR_LOG_SEVERITY_ERROR  ? spdlog::level::err
      : args->severity == GPR_LOG_SEVERITY_INFO ? spdlog::level::info
                                                : spdlog::level::debug;
  const char* file = args->file != nullptr ? args->file : "?";
  const char* slash = std::strrchr(file, '/');
  spdlog::log(level, "grpc {}:{}: {}", slash != nullptr ? slash + 1 : file, args->line,
              args->message != nullptr ? args->message : "");
}

// %* in a pattern: the message as the body of a JSON string (quotes,
// backslashes and control characters escaped; a byte of ill-formed UTF-8,
// which no JSON parser need accept, as U+FFFD).
class JsonMessageFlag : public spdlog::custom_flag_formatter {
 public:
  void format(const spdlog::details::log_msg& msg, const std::tm&,
              spdlog::memory_buf_t& dest) override {
    static constexpr char kHex[] = "0123456789abcdef";
    const std::string_view text(msg.payload.data(), msg.payload.size());
    for (size_t i = 0; i < text.size(); ++i) {
      const char c = text[i];
      const auto u = static_cast<unsigned char>(c);
      if (c == '"' || c == '\\') {
        dest.push_back('\\');
        dest.push_back(c);
      } else if (u < 0x20) {
        const char escaped[] = {'\\', 'u', '0', '0', kHex[u >> 4], kHex[u & 15]};
        dest.append(escaped, escaped + sizeof(escaped));
      } else if (u < 0x80) {
        dest.push_back(c);
      } else if (const size_t length =
                     Utf8SequenceLength(absl::string_view(text.data(), text.size()), i);
                 length == 0) {
        static constexpr std::string_view kReplacement = "\\ufffd";
        dest.append(kReplacement.data(), kReplacement.data() + kReplacement.size());
      } else {
        dest.append(text.data() + i, text.data() + i + length);
        i += length - 1;
      }
    }
  }
  std::unique_ptr<custom_flag_formatter> clone() const override {
    return std::make_unique<JsonMessageFlag>();
  }
};

void SetUpLogging(const DaemonOptions& options) {
  spdlog::set_level(spdlog::level::from_str(options.log_level));
  if (options.log_format == "json") {
    spdlog::set_formatter(NewJsonLogFormatter(options.name));
  } else {
    spdlog::set_pattern(absl::StrCat("%Y-%m-%dT%H:%M:%S.%e %^%l%$ ", options.name, ": %v"));
  }
  // gRPC logs errors by default; more when our level asks for it.
  gpr_set_log_verbosity(options.log_level == "trace" || options.log_level == "debug"
                            ? GPR_LOG_SEVERITY_DEBUG
                            : GPR_LOG_SEVERITY_ERROR);
  gpr_set_log_function(GrpcLogToSpdlog);
}

void WritePortFile(const std::string& path, int port) {
  if (path.empty()) return;
  const std::string tmp = path + ".tmp";
  std::ofstream(tmp) << port << "\n";
  std::rename(tmp.c_str(), path.c_str());
}

}  // namespace

std::unique_ptr<spdlog::formatter> NewJsonLogFormatter(const std::string& daemon_name) {
  auto formatter = std::make_unique<spdlog::pattern_formatter>();
  formatter->add_flag<JsonMessageFlag>('*').set_pattern(
      absl::StrCat(R"({"time":"%Y-%m-%dT%H:%M:%S.%e%z","level":"%l","daemon":")", daemon_name,
                   R"(","pid":%P,"message":"%*"})"));
  return formatter;
}

std::string HostOf(const std::string& address) {
  const size_t colon = address.rfind(':');
  return colon == std::string::npos ? address : address.substr(0, colon);
}

std::string Hostname() {
  char buffer[256] = {};
  if (gethostname(buffer, sizeof(buffer) - 1) != 0) return "";
  return buffer;
}

void AddDaemonFlags(CLI::App* app, DaemonOptions* o) {
  app->set_version_flag("--version", absl::StrCat("rpgpe-", o->name, " ", VersionString()));
  if (o->has_listen_flag) {
    app->add_option("--listen", o->listen, "HOST:PORT to serve on (port 0 picks a free one)")
        ->capture_default_str();
  }
  app->add_option("--port-file", o->port_file,
                  o->has_listen_flag
                      ? "write the bound port to this file once serving"
                      : "write the bound --health-listen port to this file once serving");
  app->add_option("--log-level", o->log_level, "trace, debug, info, warn, error")
      ->capture_default_str()
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));
  app->add_option("--log-format", o->log_format, "text, or json (one object per line)")
      ->capture_default_str()
      ->check(CLI::IsMember({"text", "json"}));
  app->add_option("--max-message-mb", o->max_message_mb, "largest gRPC message accepted or sent")
      ->capture_default_str()
      ->check(CLI::Range(1, 2047));
  app->add_option("--health-listen", o->health_listen,
                  "also serve grpc.health.v1.Health alone, in plaintext, on HOST:PORT "
                  "(for Kubernetes gRPC probes, which cannot do TLS or tokens)");
  app->add_option("--metrics-listen", o->metrics_listen,
                  "serve Prometheus metrics (GET /metrics, HTTP/1.1) on HOST:PORT (port 0 picks "
                  "a free one); loopback only unless TLS (then HTTPS with --tls-cert) or "
                  "--insecure, as for --listen");
  app->add_option("--metrics-port-file", o->metrics_port_file,
                  "write the bound --metrics-listen port to this file once serving");
  AddTransportFlags(app, &o->transport, /*daemon=*/true, /*dials=*/!o->has_listen_flag);
}

std::optional<int> ParseDaemonFlags(CLI::App& app, int argc, const char* const* argv) {
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);  // prints help, version or the error
    return code == 0 ? kExitOk : kExitUsage;
  }
  return std::nullopt;
}

absl::Status PrepareDaemon(DaemonOptions* o) {
  o->transport.max_message_bytes = o->max_message_mb << 20;
  if (absl::Status s = ResolveTransport(&o->transport, /*daemon=*/true); !s.ok()) return s;
  if (!o->listen.empty()) {
    if (absl::Status s = CheckListenAddress(o->listen, o->transport); !s.ok()) return s;
  }
  if (!o->metrics_listen.empty()) {
    if (absl::Status s = CheckMetricsListen(o->metrics_listen, o->transport); !s.ok()) return s;
  } else if (!o->metrics_port_file.empty()) {
    return absl::InvalidArgumentError("--metrics-port-file: needs --metrics-listen");
  }
  // Debian's abseil is built without NDEBUG, which turns on absl::Mutex
  // deadlock detection (a global graph updated on every lock; 4% of the
  // coordinator's CPU under load). Lock order is checked by the tests.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  BlockTerminationSignals();
  SetUpLogging(*o);
  spdlog::info("rpgpe-{} {} starting (pid {})", o->name, VersionString(), getpid());
  if (!o->listen.empty() && o->transport.insecure && !IsLoopbackHost(o->listen) &&
      !o->transport.tls_server() && o->transport.token.empty()) {
    spdlog::warn(
        "--insecure: serving {} without TLS or token; anyone who can reach it can call every "
        "method",
        o->listen);
  }
  if (!o->metrics_listen.empty() && o->transport.insecure && !IsLoopbackHost(o->metrics_listen) &&
      !o->transport.tls_server() && o->transport.token.empty()) {
    spdlog::warn("--insecure: serving metrics on {} without TLS or token", o->metrics_listen);
  }
  return absl::OkStatus();
}

std::optional<int> InitDaemon(CLI::App& app, int argc, const char* const* argv,
                              DaemonOptions* options,
                              const std::function<absl::Status()>& validate) {
  if (std::optional<int> code = ParseDaemonFlags(app, argc, argv)) return code;
  if (validate) {
    if (absl::Status s = validate(); !s.ok()) return ExitForStartupError(s);
  }
  if (absl::Status s = PrepareDaemon(options); !s.ok()) return ExitForStartupError(s);
  return std::nullopt;
}

int ServeUntilSignal(DaemonServers& servers, const std::function<void()>& shutdown,
                     std::chrono::milliseconds grace) {
  const int signal_number = WaitForTerminationSignal();
  spdlog::info("signal {} received: shutting down", signal_number);
  if (shutdown) shutdown();
  servers.Shutdown(std::chrono::system_clock::now() + grace);
  spdlog::info("stopped");
  return kExitOk;
}

int ExitForStartupError(const absl::Status& status) {
  std::cerr << "error: " << status.message() << std::endl;
  return status.code() == absl::StatusCode::kInvalidArgument ||
                 status.code() == absl::StatusCode::kFailedPrecondition
             ? kExitUsage
             : kExitFailure;
}

DaemonServers::~DaemonServers() { Shutdown(std::chrono::system_clock::now()); }

void DaemonServers::SetServingStatus(const std::string& service, bool serving) {
  for (grpc::Server* server : {server_.get(), health_server_.get()}) {
    if (server == nullptr) continue;
    if (grpc::HealthCheckServiceInterface* health = server->GetHealthCheckService()) {
      health->SetServingStatus(service, serving);
    }
  }
}

void DaemonServers::Shutdown(std::chrono::system_clock::time_point deadline) {
  if (metrics_) metrics_->Stop();  // first: its callbacks read the daemon's parts
  if (server_) server_->Shutdown(deadline);
  if (health_server_) health_server_->Shutdown(std::chrono::system_clock::now());
  server_.reset();
  health_server_.reset();
}

absl::StatusOr<std::unique_ptr<DaemonServers>> StartServers(
    const DaemonOptions& o, const std::vector<grpc::Service*>& services,
    const metrics::Registry* metrics) {
  std::unique_ptr<DaemonServers> servers(new DaemonServers);
  grpc::EnableDefaultHealthCheckService(true);
  // Reflection (for grpcurl) also gives a health-only server a service of
  // its own, without which gRPC refuses to start a server of health alone.
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  if (!o.listen.empty()) {
    grpc::ServerBuilder builder;
    builder.AddListeningPort(o.listen, ServerCredentialsFor(o.transport), &servers->port_);
    for (grpc::Service* service : services) builder.RegisterService(service);
    builder.SetMaxReceiveMessageSize(o.transport.max_message_bytes);
    builder.SetMaxSendMessageSize(o.transport.max_message_bytes);
    // Keepalive pings from clients (workers ping every 20 s on their
    // sessions) are always welcome: no GOAWAY "too_many_pings" for a
    // session that was idle for a while.
    builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 5000);
    builder.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PING_STRIKES, 0);
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
    servers->server_ = builder.BuildAndStart();
    if (!servers->server_ || servers->port_ == 0) {
      return absl::UnavailableError(absl::StrCat("cannot listen on --listen ", o.listen));
    }
    spdlog::info("listening on {}:{} ({}{})", HostOf(o.listen), servers->port_,
                 o.transport.tls_server() ? (o.transport.mtls ? "mTLS" : "TLS") : "plaintext",
                 o.transport.token.empty() ? "" : ", bearer token");
  }
  if (!o.health_listen.empty()) {
    grpc::ServerBuilder builder;
    builder.AddListeningPort(o.health_listen, grpc::InsecureServerCredentials(),
                             &servers->health_port_);
    servers->health_server_ = builder.BuildAndStart();  // the default health service only
    if (!servers->health_server_ || servers->health_port_ == 0) {
      return absl::UnavailableError(
          absl::StrCat("cannot listen on --health-listen ", o.health_listen));
    }
    spdlog::info("health service on {}:{} (plaintext, health only)", HostOf(o.health_listen),
                 servers->health_port_);
  }
  if (!o.metrics_listen.empty()) {
    static const metrics::Registry* const kEmpty = new metrics::Registry;
    absl::StatusOr<std::unique_ptr<MetricsServer>> server =
        MetricsServer::Start(o.metrics_listen, o.transport, metrics != nullptr ? metrics : kEmpty);
    if (!server.ok()) return server.status();
    servers->metrics_ = *std::move(server);
    spdlog::info("metrics on {}://{}:{}/metrics", servers->metrics_->tls() ? "https" : "http",
                 HostOf(o.metrics_listen), servers->metrics_->port());
  }
  WritePortFile(o.port_file, servers->port_ != 0 ? servers->port_ : servers->health_port_);
  if (servers->metrics_) WritePortFile(o.metrics_port_file, servers->metrics_->port());
  return servers;
}

}  // namespace rpgpe
