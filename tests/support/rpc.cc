#include "tests/support/rpc.h"

#include <grpcpp/generic/generic_stub.h>
#include <gtest/gtest.h>

#include <condition_variable>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "tests/support/process.h"

namespace rpgpe::testing {

std::unique_ptr<v1::Coordinator::Stub> Connect(const std::string& address) {
  return v1::Coordinator::NewStub(grpc::CreateChannel(address, grpc::InsecureChannelCredentials()));
}

std::string Submit(const std::string& address, const std::vector<std::string>& job_flags) {
  std::vector<std::string> argv = {BinDir() + "/rpgpe", "submit", "--coordinator", address,
                                   "--output",          "json"};
  argv.insert(argv.end(), job_flags.begin(), job_flags.end());
  CommandResult r = RunCommand(argv);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  if (r.exit_code != 0) return "";
  return nlohmann::json::parse(r.out).at("id").get<std::string>();
}

bool IsFinal(const v1::Job& job) {
  return job.state() == v1::JOB_STATE_SUCCEEDED || job.state() == v1::JOB_STATE_FAILED ||
         job.state() == v1::JOB_STATE_CANCELLED;
}

v1::Job WaitForState(v1::Coordinator::Stub* stub, const std::string& id,
                     const std::function<bool(const v1::Job&)>& done, int timeout_ms) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  v1::Job job;
  while (std::chrono::steady_clock::now() < end) {
    v1::GetJobRequest request;
    request.set_job_id(id);
    grpc::Status s = Call(stub, &v1::Coordinator::Stub::GetJob, request, &job);
    if (s.ok() && done(job)) return job;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ADD_FAILURE() << "timed out waiting for job " << id << "; last state "
                << v1::JobState_Name(job.state()) << " at iteration " << job.iteration();
  return job;
}

std::vector<v1::IterationRecord> History(v1::Coordinator::Stub* stub, const std::string& id) {
  v1::GetHistoryRequest request;
  request.set_job_id(id);
  std::vector<v1::IterationRecord> records;
  while (true) {  // page by page
    v1::GetHistoryResponse response;
    grpc::Status s = Call(stub, &v1::Coordinator::Stub::GetHistory, request, &response);
    EXPECT_TRUE(s.ok()) << s.error_message();
    if (!s.ok()) return records;
    records.insert(records.end(), response.records().begin(), response.records().end());
    if (response.next_page_token().empty()) return records;
    request.set_page_token(response.next_page_token());
  }
}

std::vector<v1::WorkerInfo> Workers(v1::Coordinator::Stub* stub,
                                    std::vector<v1::QuarantineInfo>* quarantined) {
  v1::ListWorkersResponse response;
  grpc::Status s =
      Call(stub, &v1::Coordinator::Stub::ListWorkers, v1::ListWorkersRequest(), &response);
  EXPECT_TRUE(s.ok()) << s.error_message();
  if (quarantined != nullptr) {
    quarantined->assign(response.quarantined().begin(), response.quarantined().end());
  }
  return {response.workers().begin(), response.workers().end()};
}

int HealthStatus(const std::string& address, const std::string& service) {
  auto channel = grpc::CreateChannel(address, grpc::InsecureChannelCredentials());
  grpc::GenericStub stub(channel);
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  // HealthCheckRequest{service}: field 1, length-delimited.
  std::string encoded;
  if (!service.empty()) {
    encoded = std::string("\x0a") + static_cast<char>(service.size()) + service;
  }
  grpc::Slice slice(encoded);
  grpc::ByteBuffer request(&slice, 1);
  grpc::ByteBuffer response;
  std::mutex mu;
  std::condition_variable cv;
  bool done = false;
  grpc::Status status;
  stub.UnaryCall(&context, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request, &response,
                 [&](grpc::Status s) {
                   std::lock_guard<std::mutex> lock(mu);
                   status = s;
                   done = true;
                   cv.notify_all();
                 });
  {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] { return done; });
  }
  if (!status.ok()) return -static_cast<int>(status.error_code());
  std::vector<grpc::Slice> slices;
  if (!response.Dump(&slices).ok()) return -static_cast<int>(grpc::StatusCode::INTERNAL);
  std::string bytes;
  for (const grpc::Slice& s : slices) {
    bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  }
  // HealthCheckResponse{status}: field 1, varint (absent: 0, UNKNOWN).
  return bytes.size() == 2 && bytes[0] == '\x08' ? bytes[1] : 0;
}

}  // namespace rpgpe::testing
