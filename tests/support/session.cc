#include "tests/support/session.h"

#include <map>
#include <thread>

namespace rpgpe::testing {

RawSession::RawSession(const std::string& address)
    : channel_(grpc::CreateChannel(address, grpc::InsecureChannelCredentials())),
      stub_(v1::WorkerHub::NewStub(channel_)) {
  stream_ = stub_->Session(&context_);
  reader_ = std::thread([this] { ReadLoop(); });
}

RawSession::~RawSession() {
  context_.TryCancel();
  if (reader_.joinable()) reader_.join();
  if (!finished_) (void)stream_->Finish();
}

void RawSession::ReadLoop() {
  v1::CoordinatorMessage message;
  while (stream_->Read(&message)) {
    std::lock_guard<std::mutex> lock(mu_);
    inbox_.push_back(message);
    cv_.notify_all();
  }
  std::lock_guard<std::mutex> lock(mu_);
  ended_ = true;
  cv_.notify_all();
}

bool RawSession::Write(const v1::WorkerMessage& message) {
  std::lock_guard<std::mutex> lock(write_mu_);
  return stream_->Write(message);
}

bool RawSession::Hello(const std::string& name, int threads, const std::string& version,
                       const std::vector<v1::EnvironmentDescriptor>& environments) {
  v1::WorkerMessage m;
  m.mutable_hello()->set_name(name);
  m.mutable_hello()->set_threads(threads);
  m.mutable_hello()->set_version(version);
  for (const v1::EnvironmentDescriptor& e : environments)
    *m.mutable_hello()->add_environments() = e;
  return Write(m);
}

std::optional<v1::CoordinatorMessage> RawSession::Read(std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(mu_);
  if (!cv_.wait_for(lock, timeout, [&] { return !inbox_.empty() || ended_; })) return std::nullopt;
  if (inbox_.empty()) return std::nullopt;
  v1::CoordinatorMessage m = std::move(inbox_.front());
  inbox_.pop_front();
  return m;
}

std::optional<v1::CoordinatorMessage> RawSession::ReadUntil(v1::CoordinatorMessage::BodyCase kind,
                                                            std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    std::optional<v1::CoordinatorMessage> m =
        Read(std::chrono::duration_cast<std::chrono::milliseconds>(
            end - std::chrono::steady_clock::now()));
    if (!m.has_value()) return std::nullopt;
    if (m->body_case() == kind) return m;
  }
  return std::nullopt;
}

bool RawSession::ended() {
  std::lock_guard<std::mutex> lock(mu_);
  return ended_ && inbox_.empty();
}

grpc::Status RawSession::Finish() {
  {
    std::lock_guard<std::mutex> lock(write_mu_);
    stream_->WritesDone();
  }
  return WaitForEnd(std::chrono::seconds(10));
}

grpc::Status RawSession::WaitForEnd(std::chrono::milliseconds timeout) {
  {
    std::unique_lock<std::mutex> lock(mu_);
    if (!cv_.wait_for(lock, timeout, [&] { return ended_; })) {
      return grpc::Status(grpc::StatusCode::DEADLINE_EXCEEDED, "the stream did not end");
    }
  }
  if (reader_.joinable()) reader_.join();
  if (!finished_) {
    status_ = stream_->Finish();
    finished_ = true;
  }
  return status_;
}

// ------------------------------------------------------------ FakeHub

class FakeHub::Service final : public v1::WorkerHub::Service {
 public:
  grpc::Status Session(
      grpc::ServerContext* context,
      grpc::ServerReaderWriter<v1::CoordinatorMessage, v1::WorkerMessage>* stream) override {
    {
      std::lock_guard<std::mutex> lock(mu);
      this->stream = stream;
      this->context = context;
    }
    v1::WorkerMessage m;
    while (stream->Read(&m)) {
      std::lock_guard<std::mutex> lock(mu);
      if (m.has_hello()) {
        hello = m.hello();
        ++hellos;
        v1::CoordinatorMessage welcome;
        welcome.mutable_welcome()->set_worker_id("w-fake-1");
        welcome.mutable_welcome()->set_heartbeat_interval_ms(100);
        welcome.mutable_welcome()->set_heartbeat_timeout_ms(5000);
        stream->Write(welcome);
      } else if (m.has_heartbeat()) {
        ++heartbeats;
        v1::CoordinatorMessage ack;
        ack.mutable_heartbeat_ack();
        stream->Write(ack);
      } else if (m.has_result()) {
        results[m.result().chunk_id()] = m.result();
      }
      cv.notify_all();
      if (context->IsCancelled()) break;
    }
    std::lock_guard<std::mutex> lock(mu);
    this->stream = nullptr;
    this->context = nullptr;
    return grpc::Status::OK;
  }

  std::mutex mu;
  std::condition_variable cv;
  grpc::ServerReaderWriter<v1::CoordinatorMessage, v1::WorkerMessage>* stream = nullptr;
  grpc::ServerContext* context = nullptr;  // the open session's
  std::optional<v1::WorkerHello> hello;    // the last
  int hellos = 0;
  std::map<uint64_t, v1::ChunkResult> results;
  int heartbeats = 0;
};

FakeHub::FakeHub() : service_(std::make_unique<Service>()) {
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  builder.RegisterService(service_.get());
  server_ = builder.BuildAndStart();
  address_ = "127.0.0.1:" + std::to_string(port);
}

FakeHub::~FakeHub() { server_->Shutdown(std::chrono::system_clock::now()); }

bool FakeHub::WaitForHello(std::chrono::milliseconds timeout, v1::WorkerHello* hello) {
  std::unique_lock<std::mutex> lock(service_->mu);
  if (!service_->cv.wait_for(lock, timeout, [&] { return service_->hello.has_value(); })) {
    return false;
  }
  if (hello != nullptr) *hello = *service_->hello;
  return true;
}

bool FakeHub::WaitForHellos(int n, std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(service_->mu);
  return service_->cv.wait_for(lock, timeout, [&] { return service_->hellos >= n; });
}

void FakeHub::EndSession() {
  std::lock_guard<std::mutex> lock(service_->mu);
  if (service_->context != nullptr) service_->context->TryCancel();
}

bool FakeHub::Send(const v1::CoordinatorMessage& message) {
  std::lock_guard<std::mutex> lock(service_->mu);
  return service_->stream != nullptr && service_->stream->Write(message);
}

std::optional<v1::ChunkResult> FakeHub::ResultFor(uint64_t chunk_id,
                                                  std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(service_->mu);
  if (!service_->cv.wait_for(lock, timeout,
                             [&] { return service_->results.count(chunk_id) > 0; })) {
    return std::nullopt;
  }
  return service_->results.at(chunk_id);
}

int FakeHub::heartbeats() const {
  std::lock_guard<std::mutex> lock(service_->mu);
  return service_->heartbeats;
}

}  // namespace rpgpe::testing
