// rpgpe-worker: a stateless rollout worker. It serves EvaluateBatch on
// --listen, registers its address with the coordinator and heartbeats; when
// the coordinator forgets it (restart, or it was dropped) it registers again.
//
//   rpgpe-worker --coordinator 127.0.0.1:50051 --listen 127.0.0.1:0
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <string>
#include <thread>

#include "absl/synchronization/mutex.h"
#include "common/signals.h"
#include "proto/transport.h"
#include "worker/membership.h"
#include "worker/worker_service.h"

namespace {

std::string HostOf(const std::string& address) {
  const size_t colon = address.rfind(':');
  return colon == std::string::npos ? address : address.substr(0, colon);
}

std::string Hostname() {
  char buffer[256] = {};
  if (gethostname(buffer, sizeof(buffer) - 1) != 0) return "";
  return buffer;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"rpgpe-worker: stateless rollout worker for rpgpe-coordinator"};
  const char* env_coordinator = std::getenv("RPGPE_COORDINATOR");
  std::string coordinator = env_coordinator != nullptr ? env_coordinator : "127.0.0.1:50051";
  std::string listen = "127.0.0.1:0";
  std::string advertise;
  std::string name = Hostname();
  std::string port_file;
  std::string log_level = "info";
  int threads = 0;
  int max_message_mb = 64;
  rpgpe::TransportOptions transport;
  std::string health_listen;
  app.add_option("--coordinator", coordinator,
                 "coordinator HOST:PORT (default $RPGPE_COORDINATOR or 127.0.0.1:50051)")
      ->capture_default_str();
  app.add_option("--listen", listen, "HOST:PORT to serve on (port 0 picks a free one)")
      ->capture_default_str();
  app.add_option("--advertise", advertise,
                 "HOST:PORT the coordinator should call (default: the listen host and bound port)");
  app.add_option("--threads", threads, "rollout threads (0: one per core)")
      ->capture_default_str()
      ->check(CLI::Range(0, 4096));
  app.add_option("--name", name, "name shown by `rpgpe workers`")->capture_default_str();
  app.add_option("--port-file", port_file, "write the bound port to this file once serving");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error")
      ->capture_default_str()
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));
  app.add_option("--max-message-mb", max_message_mb, "largest gRPC message accepted or sent")
      ->capture_default_str()
      ->check(CLI::Range(1, 2047));
  app.add_option("--health-listen", health_listen,
                 "also serve grpc.health.v1.Health alone, in plaintext, on HOST:PORT "
                 "(for Kubernetes gRPC probes, which cannot do TLS or tokens)");
  rpgpe::AddTransportFlags(&app, &transport, /*daemon=*/true);
  CLI11_PARSE(app, argc, argv);
  transport.max_message_bytes = max_message_mb << 20;
  if (absl::Status s = rpgpe::ResolveTransport(&transport, /*daemon=*/true); !s.ok()) {
    std::fprintf(stderr, "error: %s\n", std::string(s.message()).c_str());
    return 2;
  }
  if (absl::Status s = rpgpe::CheckListenAddress(listen, transport); !s.ok()) {
    std::fprintf(stderr, "error: %s\n", std::string(s.message()).c_str());
    return 2;
  }

  // Debian's abseil is built without NDEBUG, which turns on absl::Mutex
  // deadlock detection (a global graph updated on every lock; 4% of the
  // coordinator's CPU under load). Our locking is checked by the tests.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  rpgpe::BlockTerminationSignals();
  spdlog::set_level(spdlog::level::from_str(log_level));
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ worker: %v");
  if (threads <= 0) threads = std::max(1u, std::thread::hardware_concurrency());

  rpgpe::WorkerService service(threads);
  grpc::EnableDefaultHealthCheckService(true);
  // Reflection (for grpcurl) also gives the --health-listen server a sync
  // service, without which gRPC refuses to start a server of health alone.
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(listen, rpgpe::ServerCredentialsFor(transport), &port);
  builder.RegisterService(&service);
  builder.SetMaxReceiveMessageSize(max_message_mb << 20);
  builder.SetMaxSendMessageSize(max_message_mb << 20);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (!server || port == 0) {
    spdlog::critical("cannot listen on {}", listen);
    return 1;
  }
  if (advertise.empty()) {
    std::string host = HostOf(listen);
    if (host == "0.0.0.0" || host == "[::]" || host.empty()) host = "127.0.0.1";
    advertise = host + ":" + std::to_string(port);
  }
  spdlog::info("serving on {}:{} with {} threads ({}{}); advertising {} to coordinator {}",
               HostOf(listen), port, threads,
               transport.tls_server() ? (transport.mtls ? "mTLS" : "TLS") : "plaintext",
               transport.token.empty() ? "" : ", bearer token", advertise, coordinator);
  if (transport.insecure && !rpgpe::IsLoopbackHost(listen) && !transport.tls_server() &&
      transport.token.empty()) {
    spdlog::warn("--insecure: serving {} without TLS or token", listen);
  }
  std::unique_ptr<grpc::Server> health_server;
  if (!health_listen.empty()) {
    grpc::ServerBuilder health_builder;
    int health_port = 0;
    health_builder.AddListeningPort(health_listen, grpc::InsecureServerCredentials(), &health_port);
    health_server = health_builder.BuildAndStart();
    if (!health_server || health_port == 0) {
      spdlog::critical("cannot listen on --health-listen {}", health_listen);
      return 1;
    }
  }
  if (!port_file.empty()) {
    std::ofstream(port_file + ".tmp") << port << "\n";
    std::rename((port_file + ".tmp").c_str(), port_file.c_str());
  }

  auto membership = std::make_unique<rpgpe::Membership>(rpgpe::MembershipOptions{
      .coordinator = coordinator,
      .advertise = advertise,
      .name = name,
      .threads = threads,
      .call_timeout_ms = 2000,
      .retry_interval_ms = 200,
      .transport = transport,
  });

  const int signal_number = rpgpe::WaitForTerminationSignal();
  spdlog::info("signal {} received: finishing in-flight batches and stopping", signal_number);
  membership.reset();  // stops heartbeating; the coordinator drops us at its timeout
  server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
  if (health_server) health_server->Shutdown(std::chrono::system_clock::now());
  spdlog::info("stopped after serving {} batches", service.batches_served());
  return 0;
}
