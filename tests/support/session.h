// Test support for worker sessions:
//   * RawSession: a worker session driven by a test, message by message, to
//     play a worker that misbehaves (bad hellos, wrong bindings, lies);
//   * FakeHub: a coordinator's WorkerHub served in the test process, to send
//     the real rpgpe-worker chunks of the test's choosing and read its answers.
#ifndef RPGPE_TESTS_SUPPORT_SESSION_H_
#define RPGPE_TESTS_SUPPORT_SESSION_H_

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <condition_variable>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe::testing {

class RawSession {
 public:
  // Opens a session to the coordinator at `address` (plaintext, no token).
  explicit RawSession(const std::string& address);
  ~RawSession();  // cancels the stream

  bool Write(const v1::WorkerMessage& message);
  // `environments`: the descriptors the hello announces (a coordinator
  // sends chunks of a job only to workers offering its environment).
  bool Hello(const std::string& name, int threads = 1, const std::string& version = "test",
             const std::vector<v1::EnvironmentDescriptor>& environments = {});
  // The next message, or nullopt when the stream ended or `timeout` passed.
  std::optional<v1::CoordinatorMessage> Read(std::chrono::milliseconds timeout);
  // Reads until a message of the given kind (skipping acks); nullopt on
  // timeout or end.
  std::optional<v1::CoordinatorMessage> ReadUntil(v1::CoordinatorMessage::BodyCase kind,
                                                  std::chrono::milliseconds timeout);
  // True once the coordinator's side of the stream has ended.
  bool ended();
  // Ends the stream from our side and returns the coordinator's status.
  grpc::Status Finish();
  // Waits for the coordinator to end the stream; returns its status.
  grpc::Status WaitForEnd(std::chrono::milliseconds timeout);

 private:
  void ReadLoop();

  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::WorkerHub::Stub> stub_;
  grpc::ClientContext context_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::WorkerMessage, v1::CoordinatorMessage>> stream_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<v1::CoordinatorMessage> inbox_;  // guarded by mu_
  bool ended_ = false;                        // guarded by mu_
  std::mutex write_mu_;
  std::thread reader_;
  bool finished_ = false;
  grpc::Status status_;
};

// A WorkerHub of the test's own: accepts sessions, records what workers
// send, and lets the test send them chunks.
class FakeHub {
 public:
  FakeHub();  // listens on 127.0.0.1, an ephemeral port
  ~FakeHub();

  std::string address() const { return address_; }
  // Waits for a worker's Hello (and answers Welcome); false on timeout.
  bool WaitForHello(std::chrono::milliseconds timeout, v1::WorkerHello* hello = nullptr);
  // Waits until `n` Hellos arrived over all sessions (a worker says Hello
  // again when it reconnects); false on timeout.
  bool WaitForHellos(int n, std::chrono::milliseconds timeout);
  // Ends the open session from the hub's side (the worker sees its stream
  // end with CANCELLED), as a coordinator that evicts it or goes away.
  void EndSession();
  // Sends a chunk to the connected worker; false when none is connected.
  bool Send(const v1::CoordinatorMessage& message);
  // The worker's result for `chunk_id`, or nullopt on timeout.
  std::optional<v1::ChunkResult> ResultFor(uint64_t chunk_id, std::chrono::milliseconds timeout);
  int heartbeats() const;

 private:
  class Service;
  std::unique_ptr<Service> service_;
  std::unique_ptr<grpc::Server> server_;
  std::string address_;
};

}  // namespace rpgpe::testing

#endif  // RPGPE_TESTS_SUPPORT_SESSION_H_
