// Test support: the coordinator's RPCs as end-to-end tests use them, over
// plaintext loopback (raw protobuf, so tests see exactly what a client gets).
#ifndef RPGPE_TESTS_SUPPORT_RPC_H_
#define RPGPE_TESTS_SUPPORT_RPC_H_

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe::testing {

std::unique_ptr<v1::Coordinator::Stub> Connect(const std::string& address);

// One unary call with a 10 s deadline.
template <typename Request, typename Response, typename Method>
grpc::Status Call(v1::Coordinator::Stub* stub, Method method, const Request& request,
                  Response* response) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  return (stub->*method)(&context, request, response);
}

// `rpgpe submit JOB_FLAGS --coordinator ADDRESS`; the new job's id ("" and a
// test failure when the CLI fails).
std::string Submit(const std::string& address, const std::vector<std::string>& job_flags);

bool IsFinal(const v1::Job& job);

// Polls GetJob until `done` holds; a test failure after timeout_ms.
v1::Job WaitForState(v1::Coordinator::Stub* stub, const std::string& id,
                     const std::function<bool(const v1::Job&)>& done, int timeout_ms);

// The whole history, page by page (GetHistory with page tokens).
std::vector<v1::IterationRecord> History(v1::Coordinator::Stub* stub, const std::string& id);

std::vector<v1::WorkerInfo> Workers(v1::Coordinator::Stub* stub,
                                    std::vector<v1::QuarantineInfo>* quarantined = nullptr);

// grpc.health.v1.Health/Check of `service` ("" is the server as a whole)
// at `address` (plaintext): 1 SERVING, 2 NOT_SERVING (the enum's values), or
// minus the gRPC status code of a failed call (e.g. -5 NOT_FOUND for a
// service the server does not know).
int HealthStatus(const std::string& address, const std::string& service = "");

}  // namespace rpgpe::testing

#endif  // RPGPE_TESTS_SUPPORT_RPC_H_
