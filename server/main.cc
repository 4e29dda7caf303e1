// rpgpe-coordinator: owns the jobs, their search distributions and lambda;
// dispatches rollout batches to registered workers; keeps every completed
// iteration in a SQLite job store.
//
//   rpgpe-coordinator --listen 127.0.0.1:50051 --db rpgpe.db
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <fstream>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "absl/synchronization/mutex.h"
#include "common/signals.h"
#include "proto/transport.h"
#include "server/clock.h"
#include "server/coordinator_service.h"
#include "server/dispatcher.h"
#include "server/job_manager.h"
#include "server/job_store.h"
#include "server/worker_client.h"
#include "server/worker_registry.h"

namespace {

std::string HostOf(const std::string& address) {
  const size_t colon = address.rfind(':');
  return colon == std::string::npos ? address : address.substr(0, colon);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"rpgpe-coordinator: runs variance-regularized PGPE jobs on rollout workers"};
  std::string listen = "127.0.0.1:50051";
  std::string db = "rpgpe.db";
  std::string port_file;
  std::string log_level = "info";
  int64_t heartbeat_interval_ms = 1000;
  int64_t heartbeat_timeout_ms = 5000;
  int max_running_jobs = 256;
  int max_message_mb = 64;
  rpgpe::DispatcherOptions dispatch;
  rpgpe::TransportOptions transport;
  std::string health_listen;
  app.add_option("--listen", listen, "HOST:PORT to serve on (port 0 picks a free one)")
      ->capture_default_str();
  app.add_option("--db", db, "SQLite job store file")->capture_default_str();
  app.add_option("--port-file", port_file, "write the bound port to this file once serving");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error")
      ->capture_default_str()
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));
  app.add_option("--heartbeat-interval-ms", heartbeat_interval_ms,
                 "how often workers are told to heartbeat")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{10}, int64_t{600'000}));
  app.add_option("--heartbeat-timeout-ms", heartbeat_timeout_ms,
                 "drop a worker whose last heartbeat is older than this")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{20}, int64_t{3'600'000}));
  app.add_option("--batch-timeout-ms", dispatch.batch_timeout_ms, "deadline of one batch call")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{10}, int64_t{86'400'000}));
  app.add_option("--max-in-flight-per-worker", dispatch.max_in_flight_per_worker)
      ->capture_default_str()
      ->check(CLI::Range(1, 1024));
  app.add_option("--chunks-per-worker", dispatch.chunks_per_worker,
                 "chunks an iteration's samples are split into, per worker, at most")
      ->capture_default_str()
      ->check(CLI::Range(1, 1024));
  app.add_option("--min-chunk-ms", dispatch.min_chunk_ms,
                 "adaptive batching: fewer, larger chunks when rollouts are cheap, keeping each "
                 "at least this long (never fewer than one per worker; 0: off)")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{0}, int64_t{600'000}));
  app.add_option("--max-attempts", dispatch.max_attempts,
                 "failed attempts of one chunk before its job fails")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000));
  app.add_flag("!--no-hedge", dispatch.hedge, "do not hedge straggler batches");
  app.add_option("--max-running-jobs", max_running_jobs)
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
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
  if (heartbeat_timeout_ms <= heartbeat_interval_ms) {
    std::fprintf(stderr,
                 "error: --heartbeat-timeout-ms (%lld) must be greater than "
                 "--heartbeat-interval-ms (%lld)\n",
                 static_cast<long long>(heartbeat_timeout_ms),
                 static_cast<long long>(heartbeat_interval_ms));
    return 2;
  }

  // Debian's abseil is built without NDEBUG, which turns on absl::Mutex
  // deadlock detection (a global graph updated on every lock; 4% of the
  // coordinator's CPU under load). Our locking is checked by the tests.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  rpgpe::BlockTerminationSignals();
  spdlog::set_level(spdlog::level::from_str(log_level));
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ coordinator: %v");

  absl::StatusOr<std::unique_ptr<rpgpe::JobStore>> store = rpgpe::OpenSqliteJobStore(db);
  if (!store.ok()) {
    spdlog::critical("cannot open job store {}: {}", db, store.status().ToString());
    return 1;
  }

  rpgpe::Clock* clock = rpgpe::SystemClock::Get();
  rpgpe::WorkerRegistry registry(clock, heartbeat_timeout_ms,
                                 rpgpe::WorkerRegistry::NewIncarnationPrefix());
  rpgpe::ChannelSettings channel_settings;
  channel_settings.transport = transport;
  rpgpe::GrpcWorkerClient worker_client(channel_settings);
  rpgpe::Dispatcher dispatcher(&registry, &worker_client, clock, dispatch);
  registry.SetChangeListener([&dispatcher] { dispatcher.NotifyChange(); });
  rpgpe::JobManagerOptions job_options;
  job_options.max_running_jobs = max_running_jobs;
  rpgpe::JobManager jobs(store->get(), &dispatcher, clock, job_options);
  rpgpe::CoordinatorService service(&jobs, &registry, heartbeat_interval_ms);

  grpc::EnableDefaultHealthCheckService(true);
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
  spdlog::info("listening on {}:{} (job store {}; {}{}{})", HostOf(listen), port, db,
               transport.tls_server() ? (transport.mtls ? "mTLS" : "TLS") : "plaintext",
               transport.token.empty() ? "" : ", bearer token", "");
  if (transport.insecure && !rpgpe::IsLoopbackHost(listen) && !transport.tls_server() &&
      transport.token.empty()) {
    spdlog::warn(
        "--insecure: serving {} without TLS or token; anyone who can reach it can "
        "submit jobs and register workers",
        listen);
  }
  std::unique_ptr<grpc::Server> health_server;
  if (!health_listen.empty()) {
    grpc::ServerBuilder health_builder;
    int health_port = 0;
    health_builder.AddListeningPort(health_listen, grpc::InsecureServerCredentials(), &health_port);
    health_server = health_builder.BuildAndStart();  // the default health service only
    if (!health_server || health_port == 0) {
      spdlog::critical("cannot listen on --health-listen {}", health_listen);
      return 1;
    }
    spdlog::info("health service on {}:{} (plaintext, health only)", HostOf(health_listen),
                 health_port);
  }
  if (!port_file.empty()) {
    std::ofstream(port_file + ".tmp") << port << "\n";
    std::rename((port_file + ".tmp").c_str(), port_file.c_str());
  }

  if (absl::Status s = jobs.Recover(); !s.ok()) {
    spdlog::critical("cannot recover jobs: {}", s.ToString());
    return 1;
  }

  std::mutex expiry_mu;
  std::condition_variable expiry_cv;
  bool stopping = false;
  std::thread expiry([&] {
    std::unique_lock<std::mutex> lock(expiry_mu);
    const auto period = std::chrono::milliseconds(std::max<int64_t>(5, heartbeat_timeout_ms / 5));
    while (!expiry_cv.wait_for(lock, period, [&] { return stopping; })) {
      registry.ExpireStale();
    }
  });

  const int signal_number = rpgpe::WaitForTerminationSignal();
  spdlog::info("signal {} received: shutting down (running jobs resume on restart)", signal_number);
  service.StopWatches();
  jobs.Shutdown();
  server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
  if (health_server) health_server->Shutdown(std::chrono::system_clock::now());
  {
    std::lock_guard<std::mutex> lock(expiry_mu);
    stopping = true;
  }
  expiry_cv.notify_all();
  expiry.join();
  spdlog::info("stopped");
  return 0;
}
