#include "server/worker_hub.h"

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "common/text.h"

namespace rpgpe {
namespace {

// "ipv4:10.0.0.5:41234" -> "10.0.0.5:41234"; "ipv6:[::1]:5" -> "[::1]:5".
std::string PeerAddress(const std::string& peer) {
  const size_t colon = peer.find(':');
  if (colon == std::string::npos) return SanitizeForLog(peer);
  return SanitizeForLog(peer.substr(colon + 1));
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

// gRPC's side of a session: reads go to the HubSession, which writes
// and finishes through this reactor (its SessionStream). Deletes itself
// when gRPC is done with the stream.
class SessionReactor final
    : public grpc::ServerBidiReactor<v1::WorkerMessage, v1::CoordinatorMessage>,
      public SessionStream {
 public:
  explicit SessionReactor(std::shared_ptr<HubSession> state) : state_(std::move(state)) {
    state_->Attach(this);
    StartRead(&incoming_);
  }

  // ---- SessionStream
  void WriteMessage(const v1::CoordinatorMessage* message) override { StartWrite(message); }
  void FinishStream(const grpc::Status& status) override { Finish(status); }

  // ---- gRPC's reactions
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
  std::shared_ptr<HubSession> state_;
};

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
  auto state =
      std::make_shared<HubSession>(this, registry_, clock_, options_, PeerAddress(context->peer()),
                                   CertificateIdentity(context), clock_->MonotonicMs());
  {
    absl::MutexLock lock(&mu_);
    sessions_.insert(state);
  }
  return new SessionReactor(state);
}

bool WorkerHub::accepting() const {
  absl::MutexLock lock(&mu_);
  return !shutting_down_;
}

void WorkerHub::Forget(const std::shared_ptr<HubSession>& session) {
  absl::MutexLock lock(&mu_);
  sessions_.erase(session);
}

void WorkerHub::Sweep() {
  std::vector<std::shared_ptr<HubSession>> sessions;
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
  std::vector<std::shared_ptr<HubSession>> sessions;
  {
    absl::MutexLock lock(&mu_);
    shutting_down_ = true;
    sessions.assign(sessions_.begin(), sessions_.end());
  }
  for (const auto& s : sessions) s->Close("the coordinator is shutting down");
  if (sweeper_.joinable()) sweeper_.join();
}

}  // namespace rpgpe
