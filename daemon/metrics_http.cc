#include "daemon/metrics_http.h"

#include <httplib.h>

#include <algorithm>
#include <atomic>
#include <chrono>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

constexpr char kFlag[] = "--metrics-listen";

struct HostPort {
  std::string host;  // brackets of an IPv6 address removed
  int port = 0;
};

absl::StatusOr<HostPort> ParseListen(const std::string& listen) {
  const size_t colon = listen.rfind(':');
  HostPort out;
  if (colon != std::string::npos && colon > 0 && listen.size() <= 512) {
    out.host = listen.substr(0, colon);
    if (out.host.size() >= 2 && out.host.front() == '[' && out.host.back() == ']') {
      out.host = out.host.substr(1, out.host.size() - 2);
    }
    const std::string port = listen.substr(colon + 1);
    if (!out.host.empty() && !port.empty() && port.size() <= 5 &&
        std::all_of(port.begin(), port.end(), ::isdigit) && absl::SimpleAtoi(port, &out.port) &&
        out.port <= 65535) {
      return out;
    }
  }
  return absl::InvalidArgumentError(
      absl::StrCat(kFlag, ": must be HOST:PORT with a port in [0, 65535] (0: a free one), got '",
                   listen.substr(0, 128), "'"));
}

}  // namespace

absl::Status CheckMetricsListen(const std::string& listen, const TransportOptions& transport) {
  if (absl::StatusOr<HostPort> parsed = ParseListen(listen); !parsed.ok()) {
    return parsed.status();
  }
  return CheckListenAddress(kFlag, listen, transport);
}

absl::StatusOr<std::unique_ptr<MetricsServer>> MetricsServer::Start(
    const std::string& listen, const TransportOptions& transport,
    const metrics::Registry* registry) {
  absl::StatusOr<HostPort> address = ParseListen(listen);
  if (!address.ok()) return address.status();
  std::unique_ptr<MetricsServer> server(new MetricsServer);
  if (transport.tls_server()) {
    server->tls_ = true;
    server->server_ =
        std::make_unique<httplib::SSLServer>(transport.tls_cert.c_str(), transport.tls_key.c_str(),
                                             transport.mtls ? transport.tls_ca.c_str() : nullptr);
    if (!server->server_->is_valid()) {
      return absl::UnavailableError(
          absl::StrCat("cannot serve ", kFlag, " ", listen, " over TLS: the certificate (",
                       transport.tls_cert, ") or key (", transport.tls_key, ") does not load"));
    }
  } else {
    server->server_ = std::make_unique<httplib::Server>();
  }
  httplib::Server& http = *server->server_;
  // Scrapes are rare and small: two threads serve them.
  http.new_task_queue = [] { return new httplib::ThreadPool(2); };
  http.set_keep_alive_max_count(100);
  // SO_REUSEADDR only: httplib's default adds SO_REUSEPORT, with which a
  // second daemon on the same port would bind too and share the scrapes.
  http.set_socket_options([](socket_t sock) {
    int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, reinterpret_cast<const void*>(&yes), sizeof(yes));
  });
  const std::string token = transport.token;
  http.Get("/metrics", [registry, token](const httplib::Request& request,
                                         httplib::Response& response) {
    if (!token.empty()) {
      const std::string given = request.get_header_value("Authorization");
      const std::string prefix = "Bearer ";
      if (given.rfind(prefix, 0) != 0 || !ConstantTimeEquals(given.substr(prefix.size()), token)) {
        response.status = 401;
        response.set_header("WWW-Authenticate", "Bearer");
        response.set_content("missing or wrong bearer token\n", "text/plain");
        return;
      }
    }
    response.set_content(registry->Render(), "text/plain; version=0.0.4; charset=utf-8");
  });
  const int port = address->port == 0 ? http.bind_to_any_port(address->host)
                   : http.bind_to_port(address->host, address->port) ? address->port
                                                                     : -1;
  if (port <= 0) {
    return absl::UnavailableError(absl::StrCat("cannot listen on ", kFlag, " ", listen));
  }
  server->port_ = port;
  auto ended = std::make_shared<std::atomic<bool>>(false);
  server->thread_ = std::thread([&http, ended] {
    http.listen_after_bind();
    ended->store(true);
  });
  // stop() is a no-op until the accept loop runs: wait for it, so that
  // Stop() right after Start() cannot leave the thread accepting for ever.
  while (!http.is_running() && !ended->load()) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return server;
}

MetricsServer::~MetricsServer() { Stop(); }

void MetricsServer::Stop() {
  if (server_) server_->stop();
  if (thread_.joinable()) thread_.join();
}

}  // namespace rpgpe
