#include "worker/worker_session.h"

#include <grpcpp/grpcpp.h>
#include <spdlog/spdlog.h>

#include <map>

#include "absl/strings/str_cat.h"
#include "common/text.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "worker/chunk_evaluator.h"

namespace rpgpe {
namespace {

int64_t NowMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

// The session's channel: reconnect backoff and HTTP/2 keepalive.
grpc::ChannelArguments SessionChannelArguments() {
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 1000);
  // GRPC_ARG_MIN_RECONNECT_BACKOFF_MS is gRPC's minimum *connect timeout*
  // (the time one attempt, TCP plus TLS handshake, may take), not a backoff.
  // Set to 100 ms it failed mTLS handshakes on a loaded machine ("timed out
  // before receiving SETTINGS frame"); the session's own welcome timeout
  // bounds a dial that never completes.
  args.SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, 5000);
  // HTTP/2 keepalive, within what the coordinator's server permits
  // (daemon/daemon.cc: pings every 5 s or more, any number without calls): the
  // session's own heartbeats already detect a silent coordinator.
  args.SetInt(GRPC_ARG_KEEPALIVE_TIME_MS, 20'000);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 10'000);
  args.SetInt(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  return args;
}

}  // namespace

struct WorkerSession::Connection {
  grpc::ClientContext context;
  std::unique_ptr<grpc::ClientReaderWriter<v1::WorkerMessage, v1::CoordinatorMessage>> stream;

  absl::Mutex write_mu;  // one Write at a time (gRPC allows one writer beside the reader)
  bool write_failed ABSL_GUARDED_BY(write_mu) = false;

  absl::Mutex mu;
  std::map<uint64_t, std::shared_ptr<std::atomic<bool>>> in_flight ABSL_GUARDED_BY(mu);
  int running ABSL_GUARDED_BY(mu) = 0;           // chunks being answered on chunk_threads_
  bool reads_ended ABSL_GUARDED_BY(mu) = false;  // the stream's last Read returned false
  bool ended ABSL_GUARDED_BY(mu) = false;
  bool welcomed ABSL_GUARDED_BY(mu) = false;
  int64_t heartbeat_interval_ms ABSL_GUARDED_BY(mu) = 1000;
  int64_t heartbeat_timeout_ms ABSL_GUARDED_BY(mu) = 5000;
  std::atomic<int64_t> last_received_ms{0};
  std::atomic<int64_t> last_sent_ms{0};  // the last message written (NowMs)

  bool Write(const v1::WorkerMessage& message) {
    absl::MutexLock lock(&write_mu);
    if (write_failed) return false;
    if (!stream->Write(message)) write_failed = true;
    last_sent_ms = NowMs();
    return !write_failed;
  }

  // Heartbeats while welcomed, until the session ends; cancels the stream
  // and returns true when the coordinator is silent for longer than the
  // heartbeat timeout (before Welcome: `welcome_timeout_ms`). A heartbeat is
  // due every interval unless the session carried traffic both ways within
  // it (any message each way, in practice answers out and chunks in: each
  // side already knows the other is alive, the coordinator counting any
  // message), so a busy worker sends no heartbeats at all.
  bool Heartbeat(int64_t welcome_timeout_ms) {
    int64_t last_beat = 0;
    absl::MutexLock lock(&mu);
    while (!ended) {
      mu.AwaitWithTimeout(absl::Condition(&ended), absl::Milliseconds(50));
      if (ended) break;
      const int64_t now = NowMs();
      const int64_t limit = welcomed ? heartbeat_timeout_ms : welcome_timeout_ms;
      if (now - last_received_ms.load() > limit) {
        context.TryCancel();
        return true;
      }
      const bool busy = now - last_sent_ms.load() < heartbeat_interval_ms &&
                        now - last_received_ms.load() < heartbeat_interval_ms;
      if (welcomed && now - last_beat >= heartbeat_interval_ms && !busy) {
        last_beat = now;
        mu.Unlock();
        v1::WorkerMessage beat;
        beat.mutable_heartbeat();
        Write(beat);
        mu.Lock();
      }
    }
    return false;
  }

  // The coordinator's Welcome: heartbeats start at its interval (>= 10 ms)
  // and timeout (>= twice the interval).
  void Welcome(const v1::SessionWelcome& w) {
    absl::MutexLock lock(&mu);
    welcomed = true;
    heartbeat_interval_ms = std::max<int64_t>(10, w.heartbeat_interval_ms());
    heartbeat_timeout_ms = std::max<int64_t>(2 * heartbeat_interval_ms, w.heartbeat_timeout_ms());
  }

  // A chunk starts (Track) and ends (Untrack); Cancel asks chunk
  // `id`, if in flight, to stop before its next rollout.
  void Track(uint64_t id, std::shared_ptr<std::atomic<bool>> cancel) {
    absl::MutexLock lock(&mu);
    in_flight[id] = std::move(cancel);
    ++running;
  }
  void Untrack(uint64_t id) {
    absl::MutexLock lock(&mu);
    in_flight.erase(id);
    --running;
  }
  void Cancel(uint64_t id) {
    absl::MutexLock lock(&mu);
    auto it = in_flight.find(id);
    if (it != in_flight.end()) it->second->store(true);
  }

  // The reader saw the stream end (EndReads); ServeOnce waits for it.
  void EndReads() {
    absl::MutexLock lock(&mu);
    reads_ended = true;
  }
  void AwaitReadsEnded() {
    absl::MutexLock lock(&mu);
    mu.Await(absl::Condition(&reads_ended));
  }

  // The stream ended: the heartbeat thread stops and every chunk in flight
  // is cancelled.
  void End() {
    absl::MutexLock lock(&mu);
    ended = true;
    for (auto& [id, cancel] : in_flight) cancel->store(true);
  }

  // Waits for every chunk in flight to end (each stops before its next rollout).
  void AwaitChunks() {
    absl::MutexLock lock(&mu);
    auto idle = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) { return running == 0; };
    mu.Await(absl::Condition(&idle));
  }
};

WorkerSession::WorkerSession(WorkerSessionOptions options, RolloutBackend* backend)
    : options_(std::move(options)), backend_(backend) {}

void WorkerSession::RegisterMetrics(metrics::Registry* r) const {
  const char* chunks_help = "Chunks evaluated and answered, by outcome.";
  r->Add("rpgpe_worker_chunks_total", chunks_help, &chunks_ok_, {{"outcome", "ok"}});
  r->Add("rpgpe_worker_chunks_total", chunks_help, &chunks_failed_, {{"outcome", "error"}});
  r->Add("rpgpe_worker_rollouts_total", "Rollouts of the chunks answered successfully.",
         &rollouts_);
  r->Add("rpgpe_worker_chunk_seconds",
         "Time to evaluate one chunk (its rollouts on the thread pool), answered or not.",
         &chunk_seconds_);
  r->Add("rpgpe_worker_sessions_total",
         "Sessions the coordinator welcomed (the first, then one per reconnect).", &sessions_);
  r->Add("rpgpe_worker_connected", "1 while a session is open and welcomed, else 0.", &connected_);
}

WorkerSession::~WorkerSession() { Stop(std::chrono::milliseconds(0)); }

std::string WorkerSession::worker_id() const {
  absl::MutexLock lock(&mu_);
  return worker_id_;
}

void WorkerSession::Start() {
  if (thread_.joinable()) return;
  thread_ = std::thread([this] { Run(); });
}

void WorkerSession::Stop(std::chrono::milliseconds grace) {
  std::shared_ptr<Connection> connection;
  {
    absl::MutexLock lock(&mu_);
    if (stopping_ && !thread_.joinable()) return;
    draining_ = true;
    connection = connection_;
  }
  if (connection) {
    // Chunks in flight are answered if they finish within the grace time.
    absl::MutexLock lock(&connection->mu);
    auto idle = [&connection]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(connection->mu) {
      return connection->in_flight.empty() || connection->ended;
    };
    connection->mu.AwaitWithTimeout(absl::Condition(&idle), absl::FromChrono(grace));
    for (auto& [id, cancel] : connection->in_flight) cancel->store(true);
  }
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
    connection = connection_;
  }
  if (connection) connection->context.TryCancel();
  if (thread_.joinable()) thread_.join();
}

void WorkerSession::Run() {
  int64_t backoff = options_.reconnect_initial_ms;
  while (true) {
    {
      absl::MutexLock lock(&mu_);
      if (stopping_) return;
    }
    const int64_t started = NowMs();
    const std::string why = ServeOnce();
    {
      absl::MutexLock lock(&mu_);
      worker_id_.clear();
      connection_.reset();
      if (stopping_) return;
    }
    if (NowMs() - started > 10 * options_.reconnect_max_ms) backoff = options_.reconnect_initial_ms;
    spdlog::warn("session with coordinator {} ended ({}); dialling again in {} ms",
                 options_.coordinator, why, backoff);
    absl::MutexLock lock(&mu_);
    mu_.AwaitWithTimeout(absl::Condition(&stopping_), absl::Milliseconds(backoff));
    backoff = std::min(2 * backoff, options_.reconnect_max_ms);
  }
}

std::string WorkerSession::ServeOnce() {
  auto connection = std::make_shared<Connection>();
  std::unique_ptr<v1::WorkerHub::Stub> stub = v1::WorkerHub::NewStub(
      ChannelFor(options_.coordinator, options_.transport, SessionChannelArguments()));
  connection->context.set_wait_for_ready(false);
  connection->stream = stub->Session(&connection->context);
  connection->last_received_ms = NowMs();
  {
    absl::MutexLock lock(&mu_);
    if (stopping_) return "stopping";
    connection_ = connection;
  }

  v1::WorkerMessage hello;
  *hello.mutable_hello() = WorkerHelloToProto(options_.hello);
  connection->Write(hello);

  // Heartbeats, and the end of a session whose coordinator is silent.
  std::atomic<bool> silent{false};
  std::thread heartbeat([this, connection, &silent] {
    if (connection->Heartbeat(options_.welcome_timeout_ms)) silent = true;
  });

  // The reading runs on chunk_threads_ (a chunk is answered on the thread
  // that read it, which first gives the reading to another of them), so that
  // this thread ends the session as soon as the stream ends: End cancels the
  // chunks in flight at once.
  chunk_threads_.Run([this, connection] { ReadMessages(connection); });
  connection->AwaitReadsEnded();

  connected_.Set(0);
  connection->End();
  heartbeat.join();
  connection->AwaitChunks();
  const grpc::Status status = connection->stream->Finish();
  if (silent) return "no word from the coordinator within the heartbeat timeout";
  return absl::StrCat(absl::StatusCodeToString(static_cast<absl::StatusCode>(status.error_code())),
                      ": ", SanitizeForLog(status.error_message()));
}

void WorkerSession::ReadMessages(const std::shared_ptr<Connection>& connection) {
  v1::CoordinatorMessage message;
  while (connection->stream->Read(&message)) {
    const auto received = std::chrono::steady_clock::now();
    connection->last_received_ms = NowMs();
    if (message.has_welcome()) {
      OnWelcome(connection.get(), message.welcome());
    } else if (message.has_chunk()) {
      if (OnChunk(connection, std::move(*message.mutable_chunk()), received)) return;
    } else if (message.has_cancel()) {
      connection->Cancel(message.cancel().chunk_id());
    }
  }
  connection->EndReads();
}

void WorkerSession::OnWelcome(Connection* connection, const v1::SessionWelcome& w) {
  connection->Welcome(w);
  {
    absl::MutexLock lock(&mu_);
    worker_id_ = SanitizeForLog(w.worker_id(), 64);
  }
  spdlog::info("joined coordinator {} as {} (heartbeat every {} ms)", options_.coordinator,
               SanitizeForLog(w.worker_id(), 64), w.heartbeat_interval_ms());
  sessions_.Increment();
  connected_.Set(1);
}

bool WorkerSession::OnChunk(const std::shared_ptr<Connection>& connection, v1::ChunkRequest request,
                            std::chrono::steady_clock::time_point received) {
  auto cancel = std::make_shared<std::atomic<bool>>(false);
  const uint64_t id = request.chunk_id();
  bool draining;
  {
    absl::MutexLock lock(&mu_);
    draining = draining_;
  }
  if (draining) {
    ChunkAnswer refused;
    refused.chunk_id = id;
    absl::StatusOr<ChunkBinding> binding = ChunkBindingFromProto(request.binding());
    if (binding.ok()) refused.binding = *binding;
    refused.results = absl::CancelledError("the worker is stopping");
    v1::WorkerMessage out;
    *out.mutable_result() = ChunkResultToProto(refused);
    connection->Write(out);
    return false;
  }
  connection->Track(id, cancel);
  if (last_evaluation_micros_.load() < kAnswerOnReaderMicros) {
    // The reading goes on on another thread, and this one, already running,
    // answers the chunk: the chunk's evaluation waits for no thread to wake.
    chunk_threads_.Run([this, connection] { ReadMessages(connection); });
    AnswerChunk(connection.get(), id, request, cancel.get(), received);
    connection->Untrack(id);
    return true;
  }
  // A long chunk gains nothing measurable from starting a thread's wake-up
  // sooner, and a chunk that follows it at once (the coordinator sends
  // several per worker when rollouts cost this much) is read sooner by this
  // thread, running, than by one woken for it.
  chunk_threads_.Run([this, connection, cancel, id, received, request = std::move(request)] {
    AnswerChunk(connection.get(), id, request, cancel.get(), received);
    connection->Untrack(id);
  });
  return false;
}

void WorkerSession::AnswerChunk(Connection* connection, uint64_t id,
                                const v1::ChunkRequest& request, const std::atomic<bool>* cancel,
                                std::chrono::steady_clock::time_point received) {
  ChunkAnswer answer;
  answer.chunk_id = id;
  absl::StatusOr<ChunkBinding> binding = ChunkBindingFromProto(request.binding());
  if (binding.ok()) answer.binding = *binding;
  absl::StatusOr<OwnedRolloutBatch> chunk = ChunkRequestFromProto(request);
  const auto started = std::chrono::steady_clock::now();
  answer.results = chunk.ok() ? EvaluateChunk(backend_, *chunk, cancel)
                              : absl::StatusOr<std::vector<RolloutResult>>(chunk.status());
  const auto evaluated = std::chrono::steady_clock::now();
  chunk_seconds_.Observe(std::chrono::duration<double>(evaluated - started).count());
  last_evaluation_micros_ =
      std::chrono::duration_cast<std::chrono::microseconds>(evaluated - started).count();
  if (cancel->load()) return;
  if (!answer.results.ok()) {
    spdlog::warn("job {} iteration {} samples [{}, {}): {}",
                 SanitizeForLog(answer.binding.job_id, 64), answer.binding.iteration,
                 answer.binding.begin, answer.binding.end, answer.results.status().ToString());
  }
  answer.worker_micros = std::chrono::duration_cast<std::chrono::microseconds>(
                             std::chrono::steady_clock::now() - received)
                             .count();
  v1::WorkerMessage out;
  *out.mutable_result() = ChunkResultToProto(answer);
  if (!connection->Write(out)) return;
  if (answer.results.ok()) {
    ++chunks_served_;
    chunks_ok_.Increment();
    rollouts_.Increment(static_cast<double>(answer.results->size()));
  } else {
    chunks_failed_.Increment();
  }
}

}  // namespace rpgpe
