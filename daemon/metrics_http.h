// The daemons' Prometheus endpoint: GET /metrics on its own HTTP/1.1
// listener (--metrics-listen HOST:PORT; the gRPC ports cannot also speak
// HTTP/1.1), answering a Registry's Render() in the text exposition format
// 0.0.4. The listener follows the rule of the daemons' other listeners
// (transport/transport.h, CheckListenAddress): loopback only, unless TLS protects
// it (then it serves HTTPS with the daemon's --tls-cert/--tls-key, and
// requires a client certificate signed by --tls-ca under --mtls) or
// --insecure is given. With a bearer token configured, a scrape must carry
// "Authorization: Bearer <token>" (Prometheus: authorization.credentials_file)
// or gets 401.
//
//   absl::StatusOr<std::unique_ptr<MetricsServer>> server =
//       MetricsServer::Start("127.0.0.1:0", transport, &registry);
//   (*server)->port();  // the bound port
//   (*server)->Stop();  // before the registry's metrics are destroyed
#ifndef RPGPE_DAEMON_METRICS_HTTP_H_
#define RPGPE_DAEMON_METRICS_HTTP_H_

#include <memory>
#include <string>
#include <thread>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "daemon/metrics.h"
#include "transport/transport.h"

namespace httplib {
class Server;
}

namespace rpgpe {

// The listen rule for --metrics-listen: OK on loopback, under TLS, or with
// --insecure (without a token, as for --listen); FailedPrecondition naming
// --metrics-listen otherwise. InvalidArgument naming the flag when it is not
// HOST:PORT with a port in [0, 65535].
absl::Status CheckMetricsListen(const std::string& listen, const TransportOptions& transport);

class MetricsServer {
 public:
  // Binds `listen` (port 0: a free one) and serves /metrics from a thread of
  // its own. Unavailable naming --metrics-listen when it cannot bind or the
  // TLS files do not load. `registry` must outlive the server.
  static absl::StatusOr<std::unique_ptr<MetricsServer>> Start(const std::string& listen,
                                                              const TransportOptions& transport,
                                                              const metrics::Registry* registry);
  ~MetricsServer();  // Stop()

  int port() const { return port_; }
  bool tls() const { return tls_; }
  // Stops accepting, ends the listener thread. Idempotent.
  void Stop();

 private:
  MetricsServer() = default;
  std::unique_ptr<httplib::Server> server_;
  std::thread thread_;
  int port_ = 0;
  bool tls_ = false;
};

}  // namespace rpgpe

#endif  // RPGPE_DAEMON_METRICS_HTTP_H_
