#include "server/hub_session.h"

#include <set>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "common/text.h"
#include "proto/convert.h"

namespace rpgpe {
namespace {

constexpr size_t kMaxNameLength = 256;
constexpr size_t kMaxVersionLength = 64;
constexpr size_t kMaxWorkerErrorLength = 2048;
constexpr int kMaxThreads = 4096;
constexpr int kMaxEnvironments = 1024;  // per worker

// What is wrong with a hello ("" when nothing).
std::string HelloError(const v1::WorkerHello& proto) {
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
  return error;
}

}  // namespace

HubSession::HubSession(SessionHost* host, WorkerRegistry* registry, Clock* clock,
                       WorkerHubOptions options, std::string peer, std::string certificate_identity,
                       int64_t opened_ms)
    : host_(host),
      registry_(registry),
      clock_(clock),
      options_(options),
      peer_(std::move(peer)),
      certificate_identity_(std::move(certificate_identity)),
      opened_ms_(opened_ms) {}

uint64_t HubSession::SendChunk(const std::string& job_id, const RolloutBatch& chunk,
                               int64_t timeout_ms, ChunkDone done) {
  v1::CoordinatorMessage message;
  uint64_t id;
  {
    absl::MutexLock lock(&mu_);
    id = next_chunk_id_++;
  }
  *message.mutable_chunk() = ChunkRequestToProto(id, job_id, chunk);
  const size_t bytes = message.ByteSizeLong();
  if (bytes > static_cast<size_t>(options_.max_message_bytes)) {
    done(CoordinatorFailure(absl::ResourceExhaustedError(absl::StrCat(
        "a chunk message of ", bytes, " bytes exceeds the coordinator's --max-message-mb (",
        options_.max_message_bytes >> 20, " MiB)"))));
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
      p.deadline_ms = clock_->MonotonicMs() + timeout_ms;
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

void HubSession::CancelChunk(uint64_t chunk_id) {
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

void HubSession::Close(const std::string& reason) {
  End(grpc::Status(grpc::StatusCode::UNAVAILABLE, reason), reason);
}

void HubSession::Attach(SessionStream* stream) {
  absl::MutexLock lock(&mu_);
  stream_ = stream;
}

std::string HubSession::worker_id() const {
  absl::MutexLock lock(&mu_);
  return worker_id_;
}

bool HubSession::EnqueueLocked(v1::CoordinatorMessage message) {
  queue_.push_back(std::move(message));
  if (writing_ || stream_ == nullptr) return false;
  writing_ = true;
  return true;
}

void HubSession::StartNextWrite() {
  SessionStream* stream = nullptr;
  {
    absl::MutexLock lock(&mu_);
    if (queue_.empty() || stream_ == nullptr || finish_requested_) {
      writing_ = false;
    } else {
      writing_message_ = std::move(queue_.front());
      queue_.pop_front();
      stream = stream_;
    }
  }
  if (stream != nullptr) {
    stream->WriteMessage(&writing_message_);
  } else {
    MaybeFinish();
  }
}

void HubSession::OnWriteDone(bool ok) {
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

void HubSession::MaybeFinish() {
  SessionStream* stream = nullptr;
  grpc::Status status;
  {
    absl::MutexLock lock(&mu_);
    if (!finish_requested_ || finish_called_ || writing_ || stream_ == nullptr) return;
    finish_called_ = true;
    stream = stream_;
    status = finish_status_;
  }
  stream->FinishStream(status);
}

void HubSession::End(const grpc::Status& status, const std::string& reason) {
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
  if (!worker_id.empty()) registry_->Remove(worker_id, reason);
  for (auto& [id, p] : pending) {
    p.done(absl::UnavailableError(absl::StrCat(
        "the session of worker ", worker_id.empty() ? "?" : worker_id, " ended: ", reason)));
  }
}

void HubSession::OnDone() {
  End(grpc::Status::OK, "the session ended");
  {
    absl::MutexLock lock(&mu_);
    stream_ = nullptr;
  }
  host_->Forget(shared_from_this());
}

bool HubSession::OnMessage(const v1::WorkerMessage& message) {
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
  (void)registry_->Touch(worker_id);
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

bool HubSession::HandleHello(const v1::WorkerHello& proto) {
  std::string error = HelloError(proto);
  if (!host_->accepting()) error = "the coordinator is shutting down";
  if (!error.empty()) {
    End(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, error),
        absl::StrCat("rejected hello from ", peer_, ": ", error));
    return false;
  }
  WorkerHello hello = WorkerHelloFromProto(proto);
  hello.name = SanitizeForLog(hello.name.empty() ? "unnamed" : hello.name, kMaxNameLength);
  hello.version = SanitizeForLog(hello.version, kMaxVersionLength);
  // The digest is ours, never the worker's word (environment_fingerprint.h).
  for (EnvironmentInfo& e : hello.environments) e.digest = DescriptorDigest(e);
  // Under mTLS the client certificate is the identity: a worker cannot shed
  // a quarantine by renaming itself. Workers sharing a certificate share its
  // fate (docs/reliability.md section 3: give each host its own). Without
  // mTLS nothing is unforgeable: name@host, with probation for every new one.
  const std::string identity = certificate_identity_.empty()
                                   ? absl::StrCat(hello.name, "@", PeerHost(peer_))
                                   : absl::StrCat("cert:", certificate_identity_);
  const std::string id = registry_->Add(hello, peer_, identity, shared_from_this());
  v1::CoordinatorMessage welcome;
  welcome.mutable_welcome()->set_worker_id(id);
  welcome.mutable_welcome()->set_heartbeat_interval_ms(options_.heartbeat_interval_ms);
  welcome.mutable_welcome()->set_heartbeat_timeout_ms(options_.heartbeat_timeout_ms);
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
    registry_->Remove(id, "the session ended while joining");
    return false;
  }
  if (start_write) StartNextWrite();
  return true;
}

void HubSession::HandleResult(const v1::ChunkResult& result) {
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
  done(ChunkReply(*std::move(answer->results), answer->worker_micros));
}

void HubSession::Sweep(int64_t now_ms, int64_t hello_timeout_ms) {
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

}  // namespace rpgpe
