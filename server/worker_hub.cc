#include "server/worker_hub.h"

#include <spdlog/spdlog.h>

#include <deque>
#include <map>
#include <set>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/environment.h"
#include "common/names.h"
#include "proto/convert.h"

namespace rpgpe {
namespace {

constexpr size_t kMaxNameLength = 256;
constexpr size_t kMaxVersionLength = 64;
constexpr size_t kMaxWorkerErrorLength = 2048;
constexpr int kMaxThreads = 4096;
constexpr int kMaxEnvironments = 1024;  // per worker

// "ipv4:10.0.0.5:41234" -> "10.0.0.5:41234"; "ipv6:[::1]:5" -> "[::1]:5".
std::string PeerAddress(const std::string& peer) {
  const size_t colon = peer.find(':');
  if (colon == std::string::npos) return SanitizeForLog(peer);
  return SanitizeForLog(peer.substr(colon + 1));
}

std::string PeerHost(const std::string& address) {
  const size_t colon = address.rfind(':');
  return colon == std::string::npos ? address : address.substr(0, colon);
}

// The client certificate's subject (or common name) under mTLS, else "".
std::string CertificateIdentity(const grpc::CallbackServerContext* context) {
  std::shared_ptr<const grpc::AuthContext> auth = context->auth_context();
  if (!auth || !auth->IsPeerAuthenticated()) return "";
  for (const char* property : {GRPC_X509_SUBJECT_PROPERTY_NAME, GRPC_X509_CN_PROPERTY_NAME}) {
    std::vector<grpc::string_ref> values = auth->FindPropertyValues(property);
    if (!values.empty()) {
      return SanitizeForLog(std::string(values[0].data(), values[0].size()));
    }
  }
  return "";
}

}  // namespace

class SessionReactor;

// One session's state, shared by its reactor (gRPC's side), the registry
// (as the worker's channel) and the hub (for sweeps and shutdown).
class SessionState : public WorkerChannel, public std::enable_shared_from_this<SessionState> {
 public:
  SessionState(WorkerHub* hub, std::string peer, std::string certificate_identity,
               int64_t opened_ms)
      : hub_(hub),
        peer_(std::move(peer)),
        certificate_identity_(std::move(certificate_identity)),
        opened_ms_(opened_ms) {}

  // ---- WorkerChannel
  uint64_t SendChunk(const std::string& job_id, const RolloutBatch& chunk, int64_t timeout_ms,
                     ChunkDone done) override {
    v1::CoordinatorMessage message;
    uint64_t id;
    {
      absl::MutexLock lock(&mu_);
      id = next_chunk_id_++;
    }
    *message.mutable_chunk() = ChunkRequestToProto(id, job_id, chunk);
    const size_t bytes = message.ByteSizeLong();
    if (bytes > static_cast<size_t>(hub_->options_.max_message_bytes)) {
      done(CoordinatorFailure(absl::ResourceExhaustedError(absl::StrCat(
          "a chunk message of ", bytes, " bytes exceeds the coordinator's --max-message-mb (",
          hub_->options_.max_message_bytes >> 20, " MiB)"))));
      return id;
    }
    bool start_write = false;
    bool accepted = false;
    {
      absl::MutexLock lock(&mu_);
      if (!finish_requested_) {
        Pending& p = pending_[id];
        p.binding = ChunkBinding{job_id, chunk.iteration, chunk.begin, chunk.end, chunk.kind};
        p.done = std::move(done);
        p.deadline_ms = hub_->clock_->MonotonicMs() + timeout_ms;
        start_write = EnqueueLocked(std::move(message));
        accepted = true;
      }
    }
    if (!accepted) {
      done(absl::UnavailableError(absl::StrCat("the session of worker ", worker_id(), " ended")));
      return id;
    }
    if (start_write) StartNextWrite();
    return id;
  }

  void CancelChunk(uint64_t chunk_id) override {
    ChunkDone done;
    bool start_write = false;
    {
      absl::MutexLock lock(&mu_);
      auto it = pending_.find(chunk_id);
      if (it == pending_.end()) return;
      done = std::move(it->second.done);
      pending_.erase(it);
      if (!finish_requested_) {
        v1::CoordinatorMessage message;
        message.mutable_cancel()->set_chunk_id(chunk_id);
        start_write = EnqueueLocked(std::move(message));
      }
    }
    if (start_write) StartNextWrite();
    done(absl::CancelledError("chunk cancelled by the coordinator"));
  }

  void Close(const std::string& reason) override {
    End(grpc::Status(grpc::StatusCode::UNAVAILABLE, reason), reason);
  }

  // ---- the reactor's side
  void Attach(SessionReactor* reactor) {
    absl::MutexLock lock(&mu_);
    reactor_ = reactor;
  }

  // Handles one message; false when the session must end (it is being
  // finished with the error already).
  bool OnMessage(const v1::WorkerMessage& message);
  void OnWriteDone(bool ok);
  void OnDone();

  // Ends the session: Finish with `status` (once), every chunk in flight
  // fails, the worker leaves the registry.
  void End(const grpc::Status& status, const std::string& reason);

  // Fails chunks past their deadline; closes a session without Hello.
  void Sweep(int64_t now_ms, int64_t hello_timeout_ms);

  std::string worker_id() const {
    absl::MutexLock lock(&mu_);
    return worker_id_;
  }

 private:
  struct Pending {
    ChunkBinding binding;
    ChunkDone done;
    int64_t deadline_ms = 0;
  };

  // Queues a message; true when the caller must start the write (none was
  // in progress).
  bool EnqueueLocked(v1::CoordinatorMessage message) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    queue_.push_back(std::move(message));
    if (writing_ || reactor_ == nullptr) return false;
    writing_ = true;
    return true;
  }
  void StartNextWrite();
  void MaybeFinish();
  bool HandleHello(const v1::WorkerHello& hello);
  void HandleResult(const v1::ChunkResult& result);

  WorkerHub* const hub_;
  const std::string peer_;
  const std::string certificate_identity_;
  const int64_t opened_ms_;

  mutable absl::Mutex mu_;
  SessionReactor* reactor_ ABSL_GUARDED_BY(mu_) = nullptr;
  std::string worker_id_ ABSL_GUARDED_BY(mu_);
  std::string worker_name_ ABSL_GUARDED_BY(mu_);
  uint64_t next_chunk_id_ ABSL_GUARDED_BY(mu_) = 1;
  std::map<uint64_t, Pending> pending_ ABSL_GUARDED_BY(mu_);
  std::deque<v1::CoordinatorMessage> queue_ ABSL_GUARDED_BY(mu_);
  v1::CoordinatorMessage writing_message_ ABSL_GUARDED_BY(mu_);  // alive until OnWriteDone
  bool writing_ ABSL_GUARDED_BY(mu_) = false;
  bool finish_requested_ ABSL_GUARDED_BY(mu_) = false;
  bool finish_called_ ABSL_GUARDED_BY(mu_) = false;
  grpc::Status finish_status_ ABSL_GUARDED_BY(mu_);
  bool ended_ ABSL_GUARDED_BY(mu_) = false;  // chunks failed, registry told
};

class SessionReactor : public grpc::ServerBidiReactor<v1::WorkerMessage, v1::CoordinatorMessage> {
 public:
  explicit SessionReactor(std::shared_ptr<SessionState> state) : state_(std::move(state)) {
    state_->Attach(this);
    StartRead(&incoming_);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {
      state_->End(grpc::Status::OK, "the worker closed its session (or the stream broke)");
      return;
    }
    if (state_->OnMessage(incoming_)) StartRead(&incoming_);
  }
  void OnWriteDone(bool ok) override { state_->OnWriteDone(ok); }
  void OnCancel() override {
    state_->End(grpc::Status(grpc::StatusCode::CANCELLED, "session cancelled"),
                "the session was cancelled");
  }
  void OnDone() override {
    state_->OnDone();
    delete this;
  }

 private:
  v1::WorkerMessage incoming_;
  std::shared_ptr<SessionState> state_;
};

void SessionState::StartNextWrite() {
  SessionReactor* reactor = nullptr;
  {
    absl::MutexLock lock(&mu_);
    if (queue_.empty() || reactor_ == nullptr || finish_requested_) {
      writing_ = false;
    } else {
      writing_message_ = std::move(queue_.front());
      queue_.pop_front();
      reactor = reactor_;
    }
  }
  if (reactor != nullptr) {
    reactor->StartWrite(&writing_message_);
  } else {
    MaybeFinish();
  }
}

void SessionState::OnWriteDone(bool ok) {
  if (!ok) {
    End(grpc::Status(grpc::StatusCode::UNAVAILABLE, "write failed"),
        "a write to the worker failed (the stream broke)");
    {
      absl::MutexLock lock(&mu_);
      writing_ = false;
    }
    MaybeFinish();
    return;
  }
  StartNextWrite();
}

void SessionState::MaybeFinish() {
  SessionReactor* reactor = nullptr;
  grpc::Status status;
  {
    absl::MutexLock lock(&mu_);
    if (!finish_requested_ || finish_called_ || writing_ || reactor_ == nullptr) return;
    finish_called_ = true;
    reactor = reactor_;
    status = finish_status_;
  }
  reactor->Finish(status);
}

void SessionState::End(const grpc::Status& status, const std::string& reason) {
  std::map<uint64_t, Pending> pending;
  std::string worker_id;
  {
    absl::MutexLock lock(&mu_);
    if (!finish_requested_) {
      finish_requested_ = true;
      finish_status_ = status;
      queue_.clear();
    }
    if (!ended_) {
      ended_ = true;
      pending.swap(pending_);
      worker_id = worker_id_;
    }
  }
  MaybeFinish();
  if (!worker_id.empty()) hub_->registry_->Remove(worker_id, reason);
  for (auto& [id, p] : pending) {
    p.done(absl::UnavailableError(absl::StrCat(
        "the session of worker ", worker_id.empty() ? "?" : worker_id, " ended: ", reason)));
  }
}

void SessionState::OnDone() {
  End(grpc::Status::OK, "the session ended");
  {
    absl::MutexLock lock(&mu_);
    reactor_ = nullptr;
  }
  hub_->Forget(shared_from_this());
}

bool SessionState::OnMessage(const v1::WorkerMessage& message) {
  std::string worker_id;
  {
    absl::MutexLock lock(&mu_);
    worker_id = worker_id_;
  }
  if (message.has_hello()) {
    if (!worker_id.empty()) {
      End(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "hello: sent twice"),
          "the worker said hello twice");
      return false;
    }
    return HandleHello(message.hello());
  }
  if (worker_id.empty()) {
    End(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                     "the first message of a session must be hello"),
        "a session began without hello");
    return false;
  }
  (void)hub_->registry_->Touch(worker_id);
  if (message.has_heartbeat()) {
    v1::CoordinatorMessage ack;
    ack.mutable_heartbeat_ack();
    bool start_write;
    {
      absl::MutexLock lock(&mu_);
      start_write = !finish_requested_ && EnqueueLocked(std::move(ack));
    }
    if (start_write) StartNextWrite();
  } else if (message.has_result()) {
    HandleResult(message.result());
  }
  return true;
}

bool SessionState::HandleHello(const v1::WorkerHello& proto) {
  std::string error;
  if (proto.name().size() > kMaxNameLength) {
    error =
        absl::StrCat("hello.name: at most ", kMaxNameLength, " bytes, got ", proto.name().size());
  } else if (proto.version().size() > kMaxVersionLength) {
    error = absl::StrCat("hello.version: at most ", kMaxVersionLength, " bytes");
  } else if (proto.threads() < 1 || proto.threads() > kMaxThreads) {
    error = absl::StrCat("hello.threads: must be in [1, ", kMaxThreads, "], got ", proto.threads());
  } else if (proto.environments_size() > kMaxEnvironments) {
    error = absl::StrCat("hello.environments: at most ", kMaxEnvironments, ", got ",
                         proto.environments_size());
  } else {
    std::set<std::string> names;
    for (const v1::EnvironmentDescriptor& e : proto.environments()) {
      const absl::Status valid = ValidateEnvironmentInfo(EnvironmentInfoFromProto(e));
      if (!valid.ok()) {
        error = absl::StrCat("hello.environments: ", valid.message());
        break;
      }
      if (!names.insert(e.name()).second) {
        error = absl::StrCat("hello.environments: ", QuoteForMessage(e.name()), " twice");
        break;
      }
    }
  }
  {
    absl::MutexLock hub_lock(&hub_->mu_);
    if (hub_->shutting_down_) error = "the coordinator is shutting down";
  }
  if (!error.empty()) {
    End(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, error),
        absl::StrCat("rejected hello from ", peer_, ": ", error));
    return false;
  }
  WorkerHello hello = WorkerHelloFromProto(proto);
  hello.name = SanitizeForLog(hello.name.empty() ? "unnamed" : hello.name, kMaxNameLength);
  hello.version = SanitizeForLog(hello.version, kMaxVersionLength);
  // name@host, and the certificate's subject under mTLS: one certificate is
  // often shared by every worker, so the subject alone would quarantine all
  // of them for one bad host.
  std::string identity = absl::StrCat(hello.name, "@", PeerHost(peer_));
  if (!certificate_identity_.empty()) absl::StrAppend(&identity, " [", certificate_identity_, "]");
  const std::string id = hub_->registry_->Add(hello, peer_, identity, shared_from_this());
  v1::CoordinatorMessage welcome;
  welcome.mutable_welcome()->set_worker_id(id);
  welcome.mutable_welcome()->set_heartbeat_interval_ms(hub_->options_.heartbeat_interval_ms);
  welcome.mutable_welcome()->set_heartbeat_timeout_ms(hub_->options_.heartbeat_timeout_ms);
  bool start_write;
  bool ended;
  {
    absl::MutexLock lock(&mu_);
    worker_id_ = id;
    worker_name_ = hello.name;
    ended = ended_;
    start_write = !finish_requested_ && EnqueueLocked(std::move(welcome));
  }
  if (ended) {
    // The stream ended while we were adding it: take it out again.
    hub_->registry_->Remove(id, "the session ended while joining");
    return false;
  }
  if (start_write) StartNextWrite();
  return true;
}

void SessionState::HandleResult(const v1::ChunkResult& result) {
  ChunkDone done;
  ChunkBinding expected;
  std::string worker_id;
  {
    absl::MutexLock lock(&mu_);
    auto it = pending_.find(result.chunk_id());
    if (it == pending_.end()) return;  // cancelled or timed out already: nobody waits
    done = std::move(it->second.done);
    expected = it->second.binding;
    pending_.erase(it);
    worker_id = worker_id_;
  }
  absl::StatusOr<ChunkAnswer> answer = ChunkResultFromProto(result);
  if (!answer.ok()) {
    done(absl::DataLossError(absl::StrCat("worker ", worker_id, " sent a malformed result: ",
                                          SanitizeForLog(answer.status().message()))));
    return;
  }
  if (!(answer->binding == expected)) {
    done(absl::DataLossError(absl::StrCat(
        "worker ", worker_id, " answered chunk ", result.chunk_id(),
        " with a result bound to another request (job ", SanitizeForLog(answer->binding.job_id, 64),
        ", iteration ", answer->binding.iteration, ", samples [", answer->binding.begin, ", ",
        answer->binding.end, ") instead of job ", expected.job_id, ", iteration ",
        expected.iteration, ", samples [", expected.begin, ", ", expected.end, ")")));
    return;
  }
  if (!answer->results.ok()) {
    const absl::Status& s = answer->results.status();
    done(absl::Status(s.code(), SanitizeForLog(s.message(), kMaxWorkerErrorLength)));
    return;
  }
  done(std::move(answer->results));
}

void SessionState::Sweep(int64_t now_ms, int64_t hello_timeout_ms) {
  std::vector<std::pair<uint64_t, ChunkDone>> expired;
  bool no_hello = false;
  bool start_write = false;
  {
    absl::MutexLock lock(&mu_);
    no_hello = worker_id_.empty() && !ended_ && now_ms - opened_ms_ > hello_timeout_ms;
    for (auto it = pending_.begin(); it != pending_.end();) {
      if (it->second.deadline_ms <= now_ms) {
        expired.emplace_back(it->first, std::move(it->second.done));
        if (!finish_requested_) {
          v1::CoordinatorMessage cancel;
          cancel.mutable_cancel()->set_chunk_id(it->first);
          start_write = EnqueueLocked(std::move(cancel)) || start_write;
        }
        it = pending_.erase(it);
      } else {
        ++it;
      }
    }
  }
  if (start_write) StartNextWrite();
  for (auto& [id, done] : expired) {
    done(absl::DeadlineExceededError(
        absl::StrCat("chunk ", id, " missed its deadline on worker ", worker_id())));
  }
  if (no_hello) {
    End(grpc::Status(grpc::StatusCode::DEADLINE_EXCEEDED, "no hello"),
        absl::StrCat("no hello from ", peer_, " within ", hello_timeout_ms, " ms"));
  }
}

WorkerHub::WorkerHub(WorkerRegistry* registry, Clock* clock, WorkerHubOptions options)
    : registry_(registry), clock_(clock), options_(options) {
  sweeper_ = std::thread([this] {
    absl::MutexLock lock(&mu_);
    while (!shutting_down_) {
      mu_.AwaitWithTimeout(absl::Condition(&shutting_down_), absl::Milliseconds(20));
      if (shutting_down_) break;
      mu_.Unlock();
      Sweep();
      mu_.Lock();
    }
  });
}

WorkerHub::~WorkerHub() { Shutdown(); }

grpc::ServerBidiReactor<v1::WorkerMessage, v1::CoordinatorMessage>* WorkerHub::Session(
    grpc::CallbackServerContext* context) {
  auto state = std::make_shared<SessionState>(this, PeerAddress(context->peer()),
                                              CertificateIdentity(context), clock_->MonotonicMs());
  {
    absl::MutexLock lock(&mu_);
    sessions_.insert(state);
  }
  return new SessionReactor(state);
}

void WorkerHub::Forget(const std::shared_ptr<SessionState>& session) {
  absl::MutexLock lock(&mu_);
  sessions_.erase(session);
}

void WorkerHub::Sweep() {
  std::vector<std::shared_ptr<SessionState>> sessions;
  {
    absl::MutexLock lock(&mu_);
    sessions.assign(sessions_.begin(), sessions_.end());
  }
  const int64_t now = clock_->MonotonicMs();
  for (const auto& s : sessions) s->Sweep(now, options_.heartbeat_timeout_ms);
}

int WorkerHub::sessions() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(sessions_.size());
}

void WorkerHub::Shutdown() {
  std::vector<std::shared_ptr<SessionState>> sessions;
  {
    absl::MutexLock lock(&mu_);
    shutting_down_ = true;
    sessions.assign(sessions_.begin(), sessions_.end());
  }
  for (const auto& s : sessions) s->Close("the coordinator is shutting down");
  if (sweeper_.joinable()) sweeper_.join();
}

}  // namespace rpgpe
